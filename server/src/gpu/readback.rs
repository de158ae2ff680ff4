//! Output image readback: texture -> padded buffer -> mapped with a deadline -> tightly packed RGBA8.

use std::sync::{Arc, Mutex};

use super::device::GpuContext;
use super::GpuError;

/// A rendered frame: 8-bit sRGB (encoded in the shader with the IEC 61966-2-1 curve), RGBA, alpha always 255,
/// rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GpuImage {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

impl GpuImage {
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 4] {
        let i = (y as usize * self.width as usize + x as usize) * 4;
        [self.rgba[i], self.rgba[i + 1], self.rgba[i + 2], self.rgba[i + 3]]
    }

    /// RGB8 without the alpha channel.
    pub fn to_rgb8(&self) -> Vec<u8> {
        self.rgba.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect()
    }

    /// As an `image` RGB image (what `shared::metric` compares).
    pub fn to_rgb_image(&self) -> Result<image::RgbImage, super::GpuError> {
        image::RgbImage::from_raw(self.width, self.height, self.to_rgb8())
            .ok_or_else(|| super::GpuError::Internal("readback size".into()))
    }
}

/// Bytes per row of the copy buffer: 4 bytes per pixel rounded up to COPY_BYTES_PER_ROW_ALIGNMENT (256).
pub fn padded_bytes_per_row(width: u32) -> u32 {
    (width * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT
}

/// Drops the row padding of a mapped copy.
pub fn strip_padding(data: &[u8], width: u32, height: u32, padded_row: u32) -> Vec<u8> {
    let row = width as usize * 4;
    let mut out = Vec::with_capacity(row * height as usize);
    for y in 0..height as usize {
        let start = y * padded_row as usize;
        if let Some(r) = data.get(start..start + row) {
            out.extend_from_slice(r);
        }
    }
    out
}

/// Output texture and its readback buffer, reused while the size stays the same.
pub struct OutputTarget {
    pub width: u32,
    pub height: u32,
    pub texture: wgpu::Texture,
    pub view: wgpu::TextureView,
    pub buffer: wgpu::Buffer,
    pub padded_row: u32,
}

impl OutputTarget {
    pub fn new(ctx: &GpuContext, width: u32, height: u32) -> Result<Self, GpuError> {
        let padded_row = padded_bytes_per_row(width);
        ctx.scoped("output target", || {
            let texture = ctx.device.create_texture(&wgpu::TextureDescriptor {
                label: Some("ray caster output"),
                size: wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                // Packed RGBA8 in one u32: the shader rounds exactly as documented, unlike unorm stores.
                format: wgpu::TextureFormat::R32Uint,
                usage: wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::COPY_SRC,
                view_formats: &[],
            });
            let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
            let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("readback"),
                size: padded_row as u64 * height as u64,
                usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                mapped_at_creation: false,
            });
            OutputTarget {
                width,
                height,
                texture,
                view,
                buffer,
                padded_row,
            }
        })
    }

    pub fn bytes(&self) -> u64 {
        self.width as u64 * self.height as u64 * 4 + self.buffer.size()
    }

    /// Records the texture -> buffer copy.
    pub fn encode_copy(&self, encoder: &mut wgpu::CommandEncoder) {
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &self.texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &self.buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.padded_row),
                    rows_per_image: Some(self.height),
                },
            },
            wgpu::Extent3d {
                width: self.width,
                height: self.height,
                depth_or_array_layers: 1,
            },
        );
    }

    /// Maps the buffer (after the copy was submitted), with the context's deadline, and returns the image.
    pub fn read(&self, ctx: &GpuContext) -> Result<GpuImage, GpuError> {
        let result: Arc<Mutex<Option<Result<(), wgpu::BufferAsyncError>>>> = Arc::new(Mutex::new(None));
        {
            let result = result.clone();
            self.buffer.map_async(wgpu::MapMode::Read, .., move |r| {
                if let Ok(mut slot) = result.lock() {
                    *slot = Some(r);
                }
            });
        }
        let waited = ctx.wait_until(|| result.lock().map(|r| r.is_some()).unwrap_or(true));
        if let Err(e) = waited {
            // Leave the buffer usable for the next frame once the pending map resolves or fails.
            self.buffer.unmap();
            return Err(e);
        }
        let outcome = result.lock().ok().and_then(|mut r| r.take());
        match outcome {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(GpuError::Map(e.to_string())),
            None => return Err(GpuError::Map("map callback lost".into())),
        }
        let rgba = match self.buffer.get_mapped_range(..) {
            Ok(view) => strip_padding(&view, self.width, self.height, self.padded_row),
            Err(e) => {
                self.buffer.unmap();
                return Err(GpuError::Map(e.to_string()));
            }
        };
        self.buffer.unmap();
        Ok(GpuImage {
            width: self.width,
            height: self.height,
            rgba,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padding_is_stripped() {
        assert_eq!(padded_bytes_per_row(64), 256);
        assert_eq!(padded_bytes_per_row(65), 512);
        assert_eq!(padded_bytes_per_row(1), 256);
        let (w, h) = (3u32, 2u32);
        let mut data = vec![0xEEu8; 256 * 2];
        for y in 0..2 {
            for i in 0..12 {
                data[y * 256 + i] = (y * 12 + i) as u8;
            }
        }
        assert_eq!(strip_padding(&data, w, h, 256), (0..24).collect::<Vec<u8>>());
    }
}
