//! The renderer: pipelines per variant (lazy), uploaded tables cached by content key, resident volumes keyed by
//! dataset id, one frame = one dispatch + copy + bounded wait + readback.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use super::device::{GpuConfig, GpuContext};
use super::frame::{GpuScene, Optics, SpectralMaterial, VolumeDesc};
use super::readback::{GpuImage, OutputTarget};
use super::resources::{self, content_key, EmptySpace};
use super::shaders::{self, ShaderMode, ShaderVariant};
use super::GpuError;

/// Storage buffers that are re-uploaded only when their content key changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Slot {
    Table,
    Background,
    Weights,
    Ior,
    Occupancy,
}

struct CachedBuffer {
    key: u64,
    buffer: wgpu::Buffer,
}

struct ResidentVolume {
    dims: [u32; 3],
    format: wgpu::TextureFormat,
    _texture: wgpu::Texture,
    view: wgpu::TextureView,
    bytes: u64,
    gradient: Option<(wgpu::Texture, wgpu::TextureView)>,
    empty_space: Option<EmptySpace>,
}

impl ResidentVolume {
    fn total_bytes(&self) -> u64 {
        let g = self
            .gradient
            .as_ref()
            .map_or(0, |_| self.dims.iter().map(|&d| d as u64).product::<u64>() * 8);
        self.bytes + g
    }
}

/// Timings of the last frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameStats {
    /// Upload and pipeline preparation on the CPU side (first use of a variant includes shader translation).
    pub prepare: Duration,
    /// Submission to mapped readback: the GPU work plus the copy.
    pub gpu_and_readback: Duration,
}

pub struct GpuRenderer {
    ctx: GpuContext,
    sampler: wgpu::Sampler,
    params: wgpu::Buffer,
    pipelines: HashMap<ShaderVariant, wgpu::ComputePipeline>,
    volumes: HashMap<u64, ResidentVolume>,
    buffers: HashMap<Slot, CachedBuffer>,
    output: Option<OutputTarget>,
    last_stats: FrameStats,
}

impl GpuRenderer {
    pub fn new(config: &GpuConfig) -> Result<Self, GpuError> {
        Self::from_context(GpuContext::new(config)?)
    }

    pub fn from_context(ctx: GpuContext) -> Result<Self, GpuError> {
        let (sampler, params) = ctx.scoped("renderer set-up", || {
            let sampler = ctx.device.create_sampler(&wgpu::SamplerDescriptor {
                label: Some("volume"),
                address_mode_u: wgpu::AddressMode::ClampToEdge,
                address_mode_v: wgpu::AddressMode::ClampToEdge,
                address_mode_w: wgpu::AddressMode::ClampToEdge,
                mag_filter: wgpu::FilterMode::Linear,
                min_filter: wgpu::FilterMode::Linear,
                mipmap_filter: wgpu::MipmapFilterMode::Nearest,
                ..Default::default()
            });
            let params = ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("frame params"),
                size: std::mem::size_of::<shaders::FrameParams>() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            (sampler, params)
        })?;
        Ok(Self {
            ctx,
            sampler,
            params,
            pipelines: HashMap::new(),
            volumes: HashMap::new(),
            buffers: HashMap::new(),
            output: None,
            last_stats: FrameStats::default(),
        })
    }

    pub fn context(&self) -> &GpuContext {
        &self.ctx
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
            + self.buffers.values().map(|b| b.buffer.size()).sum::<u64>()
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
            if matches!(variant.mode, ShaderMode::Km { .. })
                && !self
                    .ctx
                    .adapter
                    .get_downlevel_capabilities()
                    .flags
                    .contains(wgpu::DownlevelFlags::SHADER_F16_IN_F32)
            {
                return Err(GpuError::Unsupported("unpack2x16float (SHADER_F16_IN_F32)".into()));
            }
            let src = shaders::shader_source(variant);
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

    fn upload(&mut self, slot: Slot, key: u64, make: impl FnOnce() -> Vec<u8>) -> Result<(), GpuError> {
        if self.buffers.get(&slot).is_some_and(|b| b.key == key) {
            return Ok(());
        }
        let mut bytes = make();
        // Runtime-sized arrays need at least one element; 16 bytes covers vec4.
        if bytes.len() < 16 {
            bytes.resize(16, 0);
        }
        let max = self.ctx.device.limits().max_storage_buffer_binding_size as usize;
        if bytes.len() > max {
            return Err(GpuError::TooLarge(format!(
                "{slot:?} buffer of {} bytes (limit {max})",
                bytes.len()
            )));
        }
        self.buffers.remove(&slot);
        let (device, queue) = (&self.ctx.device, &self.ctx.queue);
        let buffer = self.ctx.scoped(&format!("{slot:?} upload"), || {
            let buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("table"),
                size: bytes.len() as u64,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            queue.write_buffer(&buffer, 0, &bytes);
            buffer
        })?;
        self.buffers.insert(slot, CachedBuffer { key, buffer });
        Ok(())
    }

    fn ensure_volume(&mut self, v: &VolumeDesc<'_>, gradient: bool, empty_space: bool) -> Result<(), GpuError> {
        let limits = self.ctx.device.limits();
        if v.dims.iter().any(|&d| d > limits.max_texture_dimension_3d) {
            return Err(GpuError::TooLarge(format!(
                "volume {:?} (3D texture limit {})",
                v.dims, limits.max_texture_dimension_3d
            )));
        }
        if self.volumes.get(&v.dataset_id).is_some_and(|r| r.dims != v.dims) {
            self.volumes.remove(&v.dataset_id);
        }
        let size = wgpu::Extent3d {
            width: v.dims[0],
            height: v.dims[1],
            depth_or_array_layers: v.dims[2],
        };
        if !self.volumes.contains_key(&v.dataset_id) {
            let format = resources::volume_format(&self.ctx.adapter, self.ctx.device.features(), &v.voxels);
            let (texels, bpt) = resources::volume_texels(&v.voxels, format);
            let (texture, view) = self.texture_3d("volume", size, format, &texels, bpt)?;
            self.volumes.insert(
                v.dataset_id,
                ResidentVolume {
                    dims: v.dims,
                    format,
                    _texture: texture,
                    view,
                    bytes: texels.len() as u64,
                    gradient: None,
                    empty_space: None,
                },
            );
        }
        let needs_grad = gradient && self.volumes.get(&v.dataset_id).is_some_and(|r| r.gradient.is_none());
        if needs_grad {
            let texels = resources::gradient_texels(v.dims, v.spacing_mm, &v.voxels);
            let tex = self.texture_3d(
                "gradient",
                size,
                wgpu::TextureFormat::Rgba16Float,
                bytemuck::cast_slice(&texels),
                8,
            )?;
            if let Some(r) = self.volumes.get_mut(&v.dataset_id) {
                r.gradient = Some(tex);
            }
        }
        if let Some(r) = self.volumes.get_mut(&v.dataset_id) {
            if empty_space && r.empty_space.is_none() {
                r.empty_space = Some(EmptySpace::build(v.dims, &v.voxels, GpuScene::BRICK_SIZE));
            }
        }
        Ok(())
    }

    fn texture_3d(
        &self,
        label: &str,
        size: wgpu::Extent3d,
        format: wgpu::TextureFormat,
        texels: &[u8],
        bytes_per_texel: u32,
    ) -> Result<(wgpu::Texture, wgpu::TextureView), GpuError> {
        let (device, queue) = (&self.ctx.device, &self.ctx.queue);
        self.ctx.scoped(label, || {
            let texture = device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D3,
                format,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            });
            // queue.write_texture has no row alignment requirement.
            queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                texels,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(size.width * bytes_per_texel),
                    rows_per_image: Some(size.height),
                },
                size,
            );
            let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
            (texture, view)
        })
    }

    /// Renders one frame; see [`super::frame`] for the conventions.
    pub fn render(&mut self, scene: &GpuScene<'_>, width: u32, height: u32) -> Result<GpuImage, GpuError> {
        let t0 = Instant::now();
        self.ctx.check_health()?;
        scene.validate(width, height)?;
        let limits = self.ctx.device.limits();
        if width > limits.max_texture_dimension_2d || height > limits.max_texture_dimension_2d {
            return Err(GpuError::TooLarge(format!(
                "image {width}x{height} (limit {})",
                limits.max_texture_dimension_2d
            )));
        }
        let variant = scene.variant();
        let vol = &scene.volume;
        self.ensure_volume(vol, variant.uses_gradient_texture(), variant.empty_space_skipping)?;
        self.upload_optics(scene, width, height)?;
        let mut bricks = [1, 1, 1];
        if let Some(transparent) = scene.transparent_entries {
            let es = self
                .volumes
                .get(&vol.dataset_id)
                .and_then(|r| r.empty_space.as_ref())
                .ok_or_else(|| GpuError::Internal("empty-space grid missing".into()))?;
            bricks = es.bricks;
            let key = content_key(&[&vol.dataset_id.to_le_bytes(), bytemuck::cast_slice(&bools(transparent))]);
            let occupancy = es.classify(transparent);
            self.upload(Slot::Occupancy, key, || bytemuck::cast_slice(&occupancy).to_vec())?;
        }
        self.pipeline(&variant)?;
        if self
            .output
            .as_ref()
            .is_none_or(|o| o.width != width || o.height != height)
        {
            self.output = None;
            self.output = Some(OutputTarget::new(&self.ctx, width, height)?);
        }
        let params = scene.params(width, height, bricks);
        let t1 = Instant::now();

        let (pipeline, output, resident) = match (
            self.pipelines.get(&variant),
            self.output.as_ref(),
            self.volumes.get(&vol.dataset_id),
        ) {
            (Some(p), Some(o), Some(r)) => (p, o, r),
            _ => return Err(GpuError::Internal("resources missing after upload".into())),
        };
        let buf = |s: Slot| {
            self.buffers
                .get(&s)
                .map(|b| b.buffer.as_entire_binding())
                .ok_or_else(|| GpuError::Internal(format!("{s:?} buffer missing")))
        };
        let mut entries = vec![
            wgpu::BindGroupEntry {
                binding: 0,
                resource: self.params.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: wgpu::BindingResource::TextureView(&resident.view),
            },
            wgpu::BindGroupEntry {
                binding: 2,
                resource: wgpu::BindingResource::Sampler(&self.sampler),
            },
            wgpu::BindGroupEntry {
                binding: 3,
                resource: wgpu::BindingResource::TextureView(&output.view),
            },
            wgpu::BindGroupEntry {
                binding: 4,
                resource: buf(Slot::Table)?,
            },
            wgpu::BindGroupEntry {
                binding: 5,
                resource: buf(Slot::Background)?,
            },
        ];
        if variant.mode != ShaderMode::Rgba {
            entries.push(wgpu::BindGroupEntry {
                binding: 6,
                resource: buf(Slot::Weights)?,
            });
        }
        if variant.mode.refracts() {
            entries.push(wgpu::BindGroupEntry {
                binding: 7,
                resource: buf(Slot::Ior)?,
            });
        }
        if variant.empty_space_skipping {
            entries.push(wgpu::BindGroupEntry {
                binding: 8,
                resource: buf(Slot::Occupancy)?,
            });
        }
        if variant.uses_gradient_texture() {
            let (_, view) = resident
                .gradient
                .as_ref()
                .ok_or_else(|| GpuError::Internal("gradient texture missing".into()))?;
            entries.push(wgpu::BindGroupEntry {
                binding: 9,
                resource: wgpu::BindingResource::TextureView(view),
            });
        }

        let ctx = &self.ctx;
        let params_buf = &self.params;
        let submission = ctx.scoped("frame submission", || {
            ctx.queue.write_buffer(params_buf, 0, bytemuck::bytes_of(&params));
            let bind_group = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("frame"),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &entries,
            });
            let mut encoder = ctx
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("frame") });
            {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("ray cast"),
                    timestamp_writes: None,
                });
                pass.set_pipeline(pipeline);
                pass.set_bind_group(0, &bind_group, &[]);
                pass.dispatch_workgroups(
                    width.div_ceil(shaders::WORKGROUP),
                    height.div_ceil(shaders::WORKGROUP),
                    1,
                );
            }
            output.encode_copy(&mut encoder);
            ctx.queue.submit([encoder.finish()])
        })?;
        ctx.wait(Some(submission))?;
        let image = output.read(ctx)?;
        self.last_stats = FrameStats {
            prepare: t1 - t0,
            gpu_and_readback: t1.elapsed(),
        };
        Ok(image)
    }

    fn upload_optics(&mut self, scene: &GpuScene<'_>, width: u32, height: u32) -> Result<(), GpuError> {
        let table_key = resources::optics_key(&scene.optics);
        match &scene.optics {
            Optics::Rgba { table, background } => {
                self.upload(Slot::Table, table_key, || {
                    bytemuck::cast_slice(&resources::pack_preintegration(table)).to_vec()
                })?;
                let bg = resources::pack_rgb_background(background);
                let key = content_key(&[
                    b"rgb",
                    bytemuck::cast_slice(&bg),
                    &[width, height].map(u32::to_le_bytes).concat(),
                ]);
                self.upload(Slot::Background, key, || bytemuck::cast_slice(&bg).to_vec())?;
            }
            Optics::Spectral {
                bands,
                material,
                weights,
                background,
            } => {
                let bands = *bands;
                match material {
                    SpectralMaterial::Km(t) => {
                        self.upload(Slot::Table, table_key, || {
                            bytemuck::cast_slice(&resources::pack_km_table(t.entries, bands, t.r, t.t)).to_vec()
                        })?;
                    }
                    SpectralMaterial::Refractive(m) => {
                        self.upload(Slot::Table, table_key, || {
                            bytemuck::cast_slice(&resources::pack_ks_table(m, bands)).to_vec()
                        })?;
                        let dispersive = m.is_dispersive(bands);
                        self.upload(Slot::Ior, table_key ^ dispersive as u64, || {
                            bytemuck::cast_slice(&resources::pack_ior(m, bands, dispersive)).to_vec()
                        })?;
                    }
                }
                let w = resources::pack_weights(weights, bands);
                self.upload(Slot::Weights, content_key(&[b"w", bytemuck::cast_slice(&w)]), || {
                    bytemuck::cast_slice(&w).to_vec()
                })?;
                let bg = resources::pack_spectral_background(background, bands);
                let key = content_key(&[b"spec", &bands.to_le_bytes(), bytemuck::cast_slice(&bg)]);
                self.upload(Slot::Background, key, || bytemuck::cast_slice(&bg).to_vec())?;
            }
        }
        Ok(())
    }

    /// The texture format the resident volume of `dataset_id` uses.
    pub fn volume_format(&self, dataset_id: u64) -> Option<wgpu::TextureFormat> {
        self.volumes.get(&dataset_id).map(|r| r.format)
    }
}

fn bools(b: &[bool]) -> Vec<u8> {
    b.iter().map(|&x| x as u8).collect()
}
