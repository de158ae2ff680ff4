//! The renderer: pipelines per variant (lazy), uploaded tables cached by the identity of the scene's `Arc`s (the
//! cache holds a clone, so an address cannot be reused while cached), resident volumes keyed by dataset id, one
//! frame = one dispatch + copy + bounded wait + readback.

use std::any::Any;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use spectravol_shared::volume::gradient::GradientVolume;
use spectravol_shared::volume::{Volume, VoxelData};

use super::device::{GpuConfig, GpuContext};
use super::readback::{GpuImage, OutputTarget};
use super::resources;
use super::shaders::{self, Binding, FrameParams, ShaderMode, ShaderVariant};
use super::GpuError;

/// How long one submission of a frame should take: frames are cast in chunks of rows and columns sized from the
/// last chunk's time, so that a frame nobody waits for stops within about this (after its first chunk, one
/// workgroup row of [`FIRST_CHUNK_COLUMNS`] pixels), while submissions stay few next to the work.
pub const BAND_TARGET: Duration = Duration::from_millis(50);

/// Columns of a frame's first chunk: one workgroup row of this many pixels, so that even a frame of minutes per row
/// stops soon after it is no longer wanted.
pub const FIRST_CHUNK_COLUMNS: u32 = 8 * shaders::WORKGROUP;

/// The next chunk `(rows, columns)` after one of `rows` x `cols` pixels took `took`, on a frame `width` wide: the
/// pixel count scaled towards [`BAND_TARGET`] (at most 4x either way), columns growing to the full width before
/// rows grow, both whole workgroups and at least one.
fn next_chunk(rows: u32, cols: u32, width: u32, took: Duration) -> (u32, u32) {
    let w = shaders::WORKGROUP;
    let ratio = (BAND_TARGET.as_secs_f64() / took.as_secs_f64().max(1e-6)).clamp(0.25, 4.0);
    let pixels = f64::from(rows) * f64::from(cols) * ratio;
    let whole = |n: f64| ((n.round() as u32).div_ceil(w) * w).max(w);
    let full = width.div_ceil(w) * w;
    let cols = whole(pixels / f64::from(w)).min(full);
    let rows = if cols >= full {
        whole(pixels / f64::from(full))
    } else {
        w
    };
    (rows, cols)
}

/// `(rows, cols)` halved (columns first, down to one workgroup each) while `cost(rows, cols)` at `secs_per_cost`
/// would take more than twice [`BAND_TARGET`].
fn bounded_chunk((mut rows, mut cols): (u32, u32), secs_per_cost: f64, cost: impl Fn(u32, u32) -> f64) -> (u32, u32) {
    let w = shaders::WORKGROUP;
    let limit = 2.0 * BAND_TARGET.as_secs_f64();
    while cost(rows, cols) * secs_per_cost > limit && (rows > w || cols > w) {
        if cols > w {
            cols = (cols / 2).div_ceil(w) * w;
        } else {
            rows = (rows / 2).div_ceil(w) * w;
        }
    }
    (rows, cols)
}

/// Tables that are re-uploaded only when their key changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum Slot {
    Table,
    Background,
    Weights,
    Ior,
    EmptyBricks,
    Ks,
    Light,
}

/// What identifies a buffer's content: the address of an `Arc` the cache keeps alive, or a content hash.
pub(crate) struct Key {
    pub id: u64,
    pub keep: Option<Arc<dyn Any + Send + Sync>>,
}

impl Key {
    pub fn of<T: Any + Send + Sync>(arc: &Arc<T>, salt: u64) -> Self {
        Self {
            id: (Arc::as_ptr(arc) as usize as u64) ^ salt.rotate_left(48),
            keep: Some(arc.clone() as Arc<dyn Any + Send + Sync>),
        }
    }
    pub fn content(id: u64) -> Self {
        Self { id, keep: None }
    }
}

struct CachedTable {
    key: u64,
    _keep: Option<Arc<dyn Any + Send + Sync>>,
    table: Table,
}

/// Where a table lives: a storage buffer, or a 2D texture of RGBA32F texels for tables that every invocation reads
/// at its own index in its inner loop. llvmpipe loads a storage buffer at per-invocation indices one lane and one
/// word at a time, each behind a bounds check and a branch on the lane's mask, and fetches texels in vector code.
enum Table {
    Buffer(wgpu::Buffer),
    Texture(UploadedTexture),
}

impl Table {
    fn bytes(&self) -> u64 {
        match self {
            Table::Buffer(b) => b.size(),
            Table::Texture(t) => t.bytes,
        }
    }

    fn binding(&self) -> wgpu::BindingResource<'_> {
        match self {
            Table::Buffer(b) => b.as_entire_binding(),
            Table::Texture(t) => wgpu::BindingResource::TextureView(&t.view),
        }
    }
}

struct ResidentGradient {
    source: Arc<GradientVolume>,
    texture: UploadedTexture,
}

/// A texture filled once on upload ([`GpuRenderer::texture`]): the view the bindings take, and the bytes it holds
/// for the memory accounting.
struct UploadedTexture {
    _texture: wgpu::Texture,
    view: wgpu::TextureView,
    bytes: u64,
}

/// A dataset's textures on the GPU, each made on the first frame of a variant that reads it.
struct ResidentVolume {
    dims: [u32; 3],
    /// The values for the linear sampler (hardware filtering), and for its variants' loads: R8Unorm for 8-bit data,
    /// R16Unorm for 16-bit data where the adapter offers it, else the normalised values as R32Float.
    sampled: Option<UploadedTexture>,
    /// The values as pairs along x in R32Uint (`resources::volume_pairs`), the storage texture exact variants read.
    pairs: Option<UploadedTexture>,
    /// The precomputed gradients as `shared` stores them (Rgba16Sint), for exact filtering.
    gradient: Option<ResidentGradient>,
    /// The same gradients as f16 (Rgba16Float) for the linear sampler (hardware filtering), made on first use.
    filtered_gradient: Option<ResidentGradient>,
}

impl ResidentVolume {
    /// The volume texture variants with (`sampled`) or without hardware filtering read.
    fn texture(&self, sampled: bool) -> Option<&UploadedTexture> {
        match sampled {
            true => self.sampled.as_ref(),
            false => self.pairs.as_ref(),
        }
    }

    fn texture_slot(&mut self, sampled: bool) -> &mut Option<UploadedTexture> {
        match sampled {
            true => &mut self.sampled,
            false => &mut self.pairs,
        }
    }

    /// The gradient texture variants with (`filtered`) or without hardware filtering read.
    fn gradient_texture(&self, filtered: bool) -> Option<&ResidentGradient> {
        match filtered {
            true => self.filtered_gradient.as_ref(),
            false => self.gradient.as_ref(),
        }
    }

    fn total_bytes(&self) -> u64 {
        let gradient = |g: &Option<ResidentGradient>| g.as_ref().map_or(0, |g| g.texture.bytes);
        let volume = |v: &Option<UploadedTexture>| v.as_ref().map_or(0, |v| v.bytes);
        volume(&self.sampled) + volume(&self.pairs) + gradient(&self.gradient) + gradient(&self.filtered_gradient)
    }
}

/// Whether the adapter's linear sampler filters 32-bit float textures (an R32Float volume, the RGBA table).
fn filters_f32(ctx: &GpuContext) -> bool {
    ctx.device.features().contains(wgpu::Features::FLOAT32_FILTERABLE)
}

/// Timings of the last frame, and the variant that rendered it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameStats {
    /// The shader variant after the adapter's and the resident volume's reductions (hardware filtering only where
    /// the volume's format filters, the table's sampler only where Rgba32Float does).
    pub variant: Option<ShaderVariant>,
    /// Upload and pipeline preparation on the CPU side (first use of a variant includes shader translation).
    pub prepare: Duration,
    /// Submission to mapped readback: the GPU work plus the copy.
    pub gpu_and_readback: Duration,
}

pub struct GpuRenderer {
    ctx: GpuContext,
    params: wgpu::Buffer,
    pipelines: HashMap<ShaderVariant, wgpu::ComputePipeline>,
    volumes: HashMap<u64, ResidentVolume>,
    tables: HashMap<Slot, CachedTable>,
    output: Option<OutputTarget>,
    last_stats: FrameStats,
    /// Linear, clamp-to-edge: the volume's sampler for variants with hardware filtering.
    linear_sampler: wgpu::Sampler,
    /// Whether hardware-filtering RGBA variants read their table through `linear_sampler`
    /// (`ShaderVariant::filtered_table`): where the adapter filters Rgba32Float, unless turned off.
    table_filtering: bool,
}

impl GpuRenderer {
    pub fn new(config: &GpuConfig) -> Result<Self, GpuError> {
        Self::from_context(GpuContext::new(config)?)
    }

    pub fn from_context(ctx: GpuContext) -> Result<Self, GpuError> {
        let params = ctx.scoped("renderer set-up", || {
            ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("frame params"),
                size: std::mem::size_of::<FrameParams>() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        })?;
        let linear_sampler = ctx.scoped("renderer set-up", || {
            ctx.device.create_sampler(&wgpu::SamplerDescriptor {
                label: Some("volume linear"),
                address_mode_u: wgpu::AddressMode::ClampToEdge,
                address_mode_v: wgpu::AddressMode::ClampToEdge,
                address_mode_w: wgpu::AddressMode::ClampToEdge,
                mag_filter: wgpu::FilterMode::Linear,
                min_filter: wgpu::FilterMode::Linear,
                mipmap_filter: wgpu::MipmapFilterMode::Nearest,
                ..Default::default()
            })
        })?;
        let table_filtering = filters_f32(&ctx);
        Ok(Self {
            ctx,
            params,
            linear_sampler,
            table_filtering,
            pipelines: HashMap::new(),
            volumes: HashMap::new(),
            tables: HashMap::new(),
            output: None,
            last_stats: FrameStats::default(),
        })
    }

    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Whether variants with hardware filtering read the RGBA pre-integration table through the linear sampler.
    pub fn filters_tables(&self) -> bool {
        self.table_filtering
    }

    /// Turns the table's sampler off (`false`: four loads weighted in f32, as on adapters that cannot filter
    /// Rgba32Float) or back on where the adapter can; for comparing the two and for testing the fallback.
    pub fn set_table_filtering(&mut self, wanted: bool) {
        self.table_filtering = wanted && filters_f32(&self.ctx);
    }

    pub fn is_lost(&self) -> bool {
        self.ctx.is_lost()
    }

    pub fn last_stats(&self) -> FrameStats {
        self.last_stats
    }

    /// Bytes of GPU memory held by this renderer's resources (volumes, gradient textures, tables, output).
    pub fn memory_used_bytes(&self) -> u64 {
        self.volumes.values().map(ResidentVolume::total_bytes).sum::<u64>()
            + self.tables.values().map(|b| b.table.bytes()).sum::<u64>()
            + self.output.as_ref().map_or(0, OutputTarget::bytes)
            + self.params.size()
    }

    /// Dataset ids currently resident.
    pub fn resident_volumes(&self) -> Vec<u64> {
        self.volumes.keys().copied().collect()
    }

    pub fn evict_volume(&mut self, dataset_id: u64) -> bool {
        self.volumes.remove(&dataset_id).is_some()
    }

    /// Creates the pipeline of `variant` now (shader translation; the driver may still compile lazily on the first
    /// dispatch, so time frames after a warm-up frame).
    pub fn prepare(&mut self, variant: &ShaderVariant) -> Result<(), GpuError> {
        self.pipeline(variant).map(|_| ())
    }

    fn pipeline(&mut self, variant: &ShaderVariant) -> Result<&wgpu::ComputePipeline, GpuError> {
        if !self.pipelines.contains_key(variant) {
            if variant.mode != ShaderMode::Rgba
                && !self
                    .ctx
                    .adapter
                    .get_downlevel_capabilities()
                    .flags
                    .contains(wgpu::DownlevelFlags::SHADER_F16_IN_F32)
            {
                return Err(GpuError::Unsupported("unpack2x16float (SHADER_F16_IN_F32)".into()));
            }
            let src = shaders::shader_source(variant).map_err(|e| GpuError::Shader(e.to_string()))?;
            let label = variant.label();
            let device = &self.ctx.device;
            let pipeline = self.ctx.scoped(&format!("pipeline {label}"), || {
                let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(&label),
                    source: wgpu::ShaderSource::Wgsl(src.into()),
                });
                device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(&label),
                    // Derived from the shader: each variant declares exactly the bindings it uses.
                    layout: None,
                    module: &module,
                    entry_point: Some(shaders::ENTRY_POINT),
                    compilation_options: Default::default(),
                    cache: None,
                })
            })?;
            self.pipelines.insert(*variant, pipeline);
        }
        self.pipelines
            .get(variant)
            .ok_or_else(|| GpuError::Internal("pipeline cache".into()))
    }

    fn storage_buffer(&self, label: &str, bytes: &[u8]) -> Result<wgpu::Buffer, GpuError> {
        let max = self.ctx.device.limits().max_storage_buffer_binding_size as usize;
        if bytes.len() > max {
            return Err(GpuError::TooLarge(format!(
                "{label} buffer of {} bytes (limit {max})",
                bytes.len()
            )));
        }
        // Runtime-sized arrays need at least one element; 16 bytes covers vec4.
        let size = bytes.len().max(16) as u64;
        let (device, queue) = (&self.ctx.device, &self.ctx.queue);
        self.ctx.scoped(label, || {
            let buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            queue.write_buffer(&buffer, 0, bytes);
            buffer
        })
    }

    /// Uploads `make()` (f32 or u32 words) into `slot` unless the slot already holds `key`.
    pub(crate) fn upload<T: bytemuck::Pod>(
        &mut self,
        slot: Slot,
        key: Key,
        make: impl FnOnce() -> Vec<T>,
    ) -> Result<(), GpuError> {
        if self.holds(slot, &key) {
            return Ok(());
        }
        let data = make();
        let buffer = self.storage_buffer(&format!("{slot:?}"), bytemuck::cast_slice(&data))?;
        self.keep_table(slot, key, Table::Buffer(buffer));
        Ok(())
    }

    /// Uploads `make()`, `width` x `height` RGBA f32 texels (x fastest), into `slot` as a 2D texture read with
    /// `textureLoad`, unless the slot already holds `key`.
    pub(crate) fn upload_texels(
        &mut self,
        slot: Slot,
        key: Key,
        [width, height]: [u32; 2],
        make: impl FnOnce() -> Vec<f32>,
    ) -> Result<(), GpuError> {
        if self.holds(slot, &key) {
            return Ok(());
        }
        let data = make();
        if data.len() as u64 != u64::from(width) * u64::from(height) * 4 {
            return Err(GpuError::Internal(format!(
                "{slot:?}: {} words for {width}x{height} texels",
                data.len()
            )));
        }
        let bytes: &[u8] = bytemuck::cast_slice(&data);
        let table = Table::Texture(self.texture(
            &format!("{slot:?}"),
            wgpu::TextureDimension::D2,
            [width, height, 1],
            wgpu::TextureFormat::Rgba32Float,
            bytes,
            // Exact variants read it as a storage texture, `filtered_table` ones through the sampler.
            true,
        )?);
        self.keep_table(slot, key, table);
        Ok(())
    }

    /// Whether `slot` holds `key`'s content already; where it does not, the slot is emptied for the new content.
    fn holds(&mut self, slot: Slot, key: &Key) -> bool {
        if self.tables.get(&slot).is_some_and(|b| b.key == key.id) {
            return true;
        }
        self.tables.remove(&slot);
        false
    }

    fn keep_table(&mut self, slot: Slot, key: Key, table: Table) {
        self.tables.insert(
            slot,
            CachedTable {
                key: key.id,
                _keep: key.keep,
                table,
            },
        );
    }

    /// Makes `volume` resident under `dataset_id` as the texture a variant reads: `sampled` for hardware filtering
    /// (see [`ResidentVolume`]).
    pub(crate) fn ensure_volume(&mut self, dataset_id: u64, volume: &Volume, sampled: bool) -> Result<(), GpuError> {
        let dims = volume.dims();
        if self.volumes.get(&dataset_id).is_some_and(|r| r.dims != dims) {
            self.volumes.remove(&dataset_id);
        }
        if self.volumes.get(&dataset_id).and_then(|r| r.texture(sampled)).is_some() {
            return Ok(());
        }
        let texture = match sampled {
            true => self.sampled_volume_texture(volume)?,
            false => self.volume_pairs_texture(volume)?,
        };
        let resident = self.volumes.entry(dataset_id).or_insert_with(|| ResidentVolume {
            dims,
            sampled: None,
            pairs: None,
            gradient: None,
            filtered_gradient: None,
        });
        *resident.texture_slot(sampled) = Some(texture);
        Ok(())
    }

    /// Makes the precomputed gradients `g` of the volume resident under `dataset_id` (after
    /// [`Self::ensure_volume`]) as the texture a variant reads: `filtered` for hardware filtering.
    pub(crate) fn ensure_gradient(
        &mut self,
        dataset_id: u64,
        g: &Arc<GradientVolume>,
        filtered: bool,
    ) -> Result<(), GpuError> {
        let dims = self
            .volumes
            .get(&dataset_id)
            .map(|r| r.dims)
            .ok_or_else(|| GpuError::Internal("gradients before their volume".into()))?;
        if g.dims() != dims {
            return Err(GpuError::InvalidScene(format!(
                "gradient volume {:?} for a volume of {dims:?}",
                g.dims()
            )));
        }
        let current = self.volumes.get(&dataset_id).and_then(|r| r.gradient_texture(filtered));
        if current.is_none_or(|c| !Arc::ptr_eq(&c.source, g)) {
            let resident = self.gradient_texture(g, filtered)?;
            if let Some(r) = self.volumes.get_mut(&dataset_id) {
                match filtered {
                    true => r.filtered_gradient = Some(resident),
                    false => r.gradient = Some(resident),
                }
            }
        }
        Ok(())
    }

    /// [`Self::texture`] in 3D.
    fn texture_3d(
        &self,
        label: &str,
        dims: [u32; 3],
        format: wgpu::TextureFormat,
        bytes: &[u8],
        storage: bool,
    ) -> Result<UploadedTexture, GpuError> {
        self.texture(label, wgpu::TextureDimension::D3, dims, format, bytes, storage)
    }

    /// A 2D (depth 1) or 3D texture of `dims` texels of `format`, filled with `bytes` (x fastest), bound as a
    /// sampled texture or (`storage`) as a read-only storage texture too.
    fn texture(
        &self,
        label: &str,
        dimension: wgpu::TextureDimension,
        dims: [u32; 3],
        format: wgpu::TextureFormat,
        bytes: &[u8],
        storage: bool,
    ) -> Result<UploadedTexture, GpuError> {
        let texel_bytes = format
            .block_copy_size(None)
            .ok_or_else(|| GpuError::Internal(format!("{label}: {format:?} has no texel size")))?;
        let expected = dims.iter().map(|&d| u64::from(d)).product::<u64>() * u64::from(texel_bytes);
        if bytes.len() as u64 != expected {
            return Err(GpuError::Internal(format!(
                "{label}: {} bytes for {dims:?} texels of {format:?}",
                bytes.len()
            )));
        }
        let limits = self.ctx.device.limits();
        let limit = match dimension {
            wgpu::TextureDimension::D3 => limits.max_texture_dimension_3d,
            _ => limits.max_texture_dimension_2d,
        };
        if dims.iter().any(|&d| d > limit) {
            return Err(GpuError::TooLarge(format!(
                "{label} {dims:?} ({dimension:?} texture limit {limit})"
            )));
        }
        let size = wgpu::Extent3d {
            width: dims[0],
            height: dims[1],
            depth_or_array_layers: dims[2],
        };
        let (device, queue) = (&self.ctx.device, &self.ctx.queue);
        self.ctx.scoped(label, || {
            let texture = device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension,
                format,
                usage: match storage {
                    true => wgpu::TextureUsages::STORAGE_BINDING,
                    false => wgpu::TextureUsages::empty(),
                } | wgpu::TextureUsages::TEXTURE_BINDING
                    | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            });
            queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                bytes,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(dims[0] * texel_bytes),
                    rows_per_image: Some(dims[1]),
                },
                size,
            );
            UploadedTexture {
                view: texture.create_view(&wgpu::TextureViewDescriptor::default()),
                _texture: texture,
                bytes: bytes.len() as u64,
            }
        })
    }

    /// The format of `volume`'s texture for the linear sampler (see [`ResidentVolume::sampled`]).
    fn sampled_volume_format(&self, volume: &Volume) -> wgpu::TextureFormat {
        let features = self.ctx.device.features();
        match volume.data() {
            VoxelData::U8(_) => wgpu::TextureFormat::R8Unorm,
            VoxelData::U16(_) if features.contains(wgpu::Features::TEXTURE_FORMAT_16BIT_NORM) => {
                wgpu::TextureFormat::R16Unorm
            }
            VoxelData::U16(_) => wgpu::TextureFormat::R32Float,
        }
    }

    /// Whether the linear sampler can filter `volume` on this adapter (R32Float only with FLOAT32_FILTERABLE).
    pub(crate) fn volume_filterable(&self, volume: &Volume) -> bool {
        self.sampled_volume_format(volume) != wgpu::TextureFormat::R32Float || filters_f32(&self.ctx)
    }

    /// The volume for the linear sampler and its variants' loads ([`ResidentVolume::sampled`]).
    fn sampled_volume_texture(&self, volume: &Volume) -> Result<UploadedTexture, GpuError> {
        let format = self.sampled_volume_format(volume);
        let bytes: Vec<u8> = match (volume.data(), format) {
            (VoxelData::U8(v), _) => v.clone(),
            (VoxelData::U16(v), wgpu::TextureFormat::R16Unorm) => bytemuck::cast_slice(v).to_vec(),
            (VoxelData::U16(_), _) => bytemuck::cast_slice(&resources::volume_values(volume)).to_vec(),
        };
        self.texture_3d("volume", volume.dims(), format, &bytes, false)
    }

    /// The volume as pairs along x for exact variants ([`ResidentVolume::pairs`]): 4 bytes per voxel whatever its
    /// type, two of the eight texels of a trilinear sample per load.
    fn volume_pairs_texture(&self, volume: &Volume) -> Result<UploadedTexture, GpuError> {
        let pairs = resources::volume_pairs(volume);
        let bytes: &[u8] = bytemuck::cast_slice(&pairs);
        let format = wgpu::TextureFormat::R32Uint;
        self.texture_3d("volume pairs", volume.dims(), format, bytes, true)
    }

    fn gradient_texture(&self, g: &Arc<GradientVolume>, filtered: bool) -> Result<ResidentGradient, GpuError> {
        let dims = g.dims();
        let texture = if filtered {
            // f16 steps for the linear sampler (`GradientVolume::filterable_f16_texels`).
            let texels = g.filterable_f16_texels();
            let format = wgpu::TextureFormat::Rgba16Float;
            self.texture_3d(
                "filtered gradient volume",
                dims,
                format,
                bytemuck::cast_slice(&texels),
                false,
            )?
        } else {
            // The i16 lanes `shared` stores, so that shading and refraction normals equal the CPU's.
            let texels = resources::gradient_texels(g);
            self.texture_3d("gradient volume", dims, wgpu::TextureFormat::Rgba16Sint, texels, true)?
        };
        Ok(ResidentGradient {
            source: g.clone(),
            texture,
        })
    }

    /// Dispatches `variant` with `params` over the resources uploaded for this frame and reads the image back.
    /// Casts the frame in chunks of rows and columns, one submission each, sized to take about [`BAND_TARGET`],
    /// asking `stop()` between them: a frame nobody waits for stops after at most one chunk ([`GpuError::Stopped`]).
    /// `cost(row, rows, col, cols)` estimates a chunk's relative work: a chunk whose estimate, at the last chunk's
    /// seconds per unit, exceeds twice the target is shrunk ([`bounded_chunk`]), so that growing over empty rows
    /// never leads into a chunk of seconds.
    pub(crate) fn dispatch(
        &mut self,
        dataset_id: u64,
        variant: &ShaderVariant,
        params: &FrameParams,
        started: Instant,
        stop: &dyn Fn() -> bool,
        cost: &dyn Fn(u32, u32, u32, u32) -> f64,
    ) -> Result<GpuImage, GpuError> {
        let (width, height) = (params.width, params.height);
        let limits = self.ctx.device.limits();
        if width > limits.max_texture_dimension_2d || height > limits.max_texture_dimension_2d {
            return Err(GpuError::TooLarge(format!(
                "image {width}x{height} (limit {})",
                limits.max_texture_dimension_2d
            )));
        }
        self.pipeline(variant)?;
        if self
            .output
            .as_ref()
            .is_none_or(|o| o.width != width || o.height != height)
        {
            self.output = None;
            self.output = Some(OutputTarget::new(&self.ctx, width, height)?);
        }
        let t1 = Instant::now();
        let (pipeline, output, resident) = match (
            self.pipelines.get(variant),
            self.output.as_ref(),
            self.volumes.get(&dataset_id),
        ) {
            (Some(p), Some(o), Some(r)) => (p, o, r),
            _ => return Err(GpuError::Internal("resources missing after upload".into())),
        };
        let cached = |s: Slot| {
            self.tables
                .get(&s)
                .map(|b| b.table.binding())
                .ok_or_else(|| GpuError::Internal(format!("{s:?} table missing")))
        };
        // Exactly the bindings the variant's shader declares (the one table in `shaders::Binding`).
        let mut entries = Vec::new();
        for binding in shaders::bindings(variant) {
            let resource = match binding {
                Binding::Params => self.params.as_entire_binding(),
                Binding::Volume => {
                    let v = resident
                        .texture(variant.hardware_filtering)
                        .ok_or_else(|| GpuError::Internal("volume texture missing".into()))?;
                    wgpu::BindingResource::TextureView(&v.view)
                }
                Binding::GradientTexture => {
                    let g = resident
                        .gradient_texture(variant.hardware_filtering)
                        .ok_or_else(|| GpuError::Internal("gradient texture missing".into()))?;
                    wgpu::BindingResource::TextureView(&g.texture.view)
                }
                Binding::Output => wgpu::BindingResource::TextureView(&output.view),
                Binding::ModeTable => cached(Slot::Table)?,
                Binding::Background => cached(Slot::Background)?,
                Binding::Weights => cached(Slot::Weights)?,
                Binding::Ior => cached(Slot::Ior)?,
                Binding::EmptyBricks => cached(Slot::EmptyBricks)?,
                Binding::VolumeSampler => wgpu::BindingResource::Sampler(&self.linear_sampler),
                Binding::KsTable => cached(Slot::Ks)?,
                Binding::LightTable => cached(Slot::Light)?,
            };
            entries.push(wgpu::BindGroupEntry {
                binding: binding.index(),
                resource,
            });
        }

        let ctx = &self.ctx;
        let params_buf = &self.params;
        let bind_group = ctx.scoped("frame bind group", || {
            ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("frame"),
                layout: &pipeline.get_bind_group_layout(shaders::BIND_GROUP),
                entries: &entries,
            })
        })?;
        // Chunks of rows x columns, one submission each, asking `stop()` before each.
        let (mut band_rows, mut cols) = (shaders::WORKGROUP, FIRST_CHUNK_COLUMNS.min(width));
        // Seconds per unit of `cost`, from the last chunk.
        let mut secs_per_cost: Option<f64> = None;
        let mut row = 0;
        while row < height {
            if let Some(rate) = secs_per_cost {
                (band_rows, _) = bounded_chunk((band_rows, cols.min(width)), rate, |r, c| cost(row, r, 0, c));
            }
            let rows = band_rows.min(height - row);
            let mut col = 0;
            while col < width {
                if stop() {
                    return Err(GpuError::Stopped);
                }
                if let Some(rate) = secs_per_cost {
                    (_, cols) = bounded_chunk((rows, cols.min(width - col)), rate, |r, c| cost(row, r, col, c));
                }
                let chunk_started = Instant::now();
                let chunk_cols = cols.min(width - col);
                let chunk = FrameParams {
                    row_offset: row,
                    col_offset: col,
                    ..*params
                };
                let last = row + rows >= height && col + chunk_cols >= width;
                let submission = ctx.scoped("frame submission", || {
                    // Written before this chunk's submission, which is waited for before the next write.
                    ctx.queue.write_buffer(params_buf, 0, bytemuck::bytes_of(&chunk));
                    let mut encoder = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                        label: Some("frame chunk"),
                    });
                    {
                        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                            label: Some("ray cast"),
                            timestamp_writes: None,
                        });
                        pass.set_pipeline(pipeline);
                        pass.set_bind_group(shaders::BIND_GROUP, &bind_group, &[]);
                        pass.dispatch_workgroups(
                            chunk_cols.div_ceil(shaders::WORKGROUP),
                            rows.div_ceil(shaders::WORKGROUP),
                            1,
                        );
                    }
                    if last {
                        output.encode_copy(&mut encoder);
                    }
                    ctx.queue.submit([encoder.finish()])
                })?;
                ctx.wait(Some(submission))?;
                col += chunk_cols;
                let took = chunk_started.elapsed();
                secs_per_cost = Some(took.as_secs_f64() / cost(row, rows, col - chunk_cols, chunk_cols).max(1e-9));
                (band_rows, cols) = next_chunk(rows, chunk_cols, width, took);
            }
            row += rows;
        }
        let image = output.read(ctx)?;
        self.last_stats = FrameStats {
            variant: Some(*variant),
            prepare: t1 - started,
            gpu_and_readback: t1.elapsed(),
        };
        Ok(image)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_whose_estimated_work_is_too_long_are_halved_columns_first() {
        let w = shaders::WORKGROUP;
        let target = BAND_TARGET.as_secs_f64();
        // Cost per pixel 1: at target / (64 w^2) seconds a unit, 128 w^2 pixels are twice the target: allowed.
        let rate = target / f64::from(64 * w * w);
        let pixels = |r: u32, c: u32| f64::from(r) * f64::from(c);
        assert_eq!(bounded_chunk((w, 128 * w), rate, pixels), (w, 128 * w));
        // Twice that: the columns halve once.
        assert_eq!(bounded_chunk((w, 256 * w), rate, pixels), (w, 128 * w));
        // Rows only once the columns are one workgroup.
        assert_eq!(bounded_chunk((512 * w, w), rate, pixels), (128 * w, w));
        // Work no chunk can keep within the target: one workgroup, never less.
        assert_eq!(bounded_chunk((4 * w, 64 * w), 1e9, pixels), (w, w));
        // Cheap work is left alone.
        assert_eq!(bounded_chunk((16 * w, 64 * w), 0.0, pixels), (16 * w, 64 * w));
    }

    #[test]
    fn chunks_grow_columns_first_and_shrink_towards_the_target_in_whole_workgroups() {
        let w = shaders::WORKGROUP;
        let (fast, slow, on_target) = (Duration::from_millis(1), Duration::from_secs(10), BAND_TARGET);
        // Columns grow 4x up to the full (workgroup-rounded) width; rows stay one workgroup meanwhile.
        assert_eq!(next_chunk(w, 8 * w, 1000, fast), (w, 32 * w));
        // Reaching the full width, what is left of the pixel budget goes to rows: 4 x 8 x 512 px over 1000 columns.
        assert_eq!(next_chunk(w, 64 * w, 1000, fast), (2 * w, 1000_u32.div_ceil(w) * w));
        // At the full width, rows grow.
        let full = 1000_u32.div_ceil(w) * w;
        assert_eq!(next_chunk(w, full, 1000, fast), (4 * w, full));
        // Slow chunks shrink rows first (at full width), then columns, never below one workgroup.
        assert_eq!(next_chunk(8 * w, full, 1000, slow), (2 * w, full));
        assert_eq!(next_chunk(w, full, 1000, slow).0, w);
        assert!(next_chunk(w, full, 1000, slow).1 < full);
        assert_eq!(next_chunk(w, w, 1000, slow), (w, w));
        assert_eq!(next_chunk(2 * w, full, 1000, on_target), (2 * w, full));
        let (r, c) = next_chunk(16, 24, 1000, Duration::ZERO);
        assert_eq!((r % w, c % w), (0, 0));
    }
}
