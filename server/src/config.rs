//! Command line and environment configuration (clap), and the explicit [`Limits`] derived from it.

use clap::{Args, Parser, Subcommand};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    name = "spectravol",
    version,
    about = "Spectral volume rendering service (RGBA, Kubelka-Munk, refractive)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTP service.
    Serve(ServeArgs),
    /// Render one frame from a JSON scene (the body of POST /api/v1/render) to an image file (PNG unless the scene gives `format`).
    Render(RenderArgs),
}

#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "SPECTRAVOL_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Directory of volume files (.nrrd, .nhdr, .nii, .nii.gz, and subdirectories of DICOM slices, one series each;
    /// created if missing), loaded at start-up as datasets `file:<relative path>`. Nothing outside it is read (`..`
    /// and symlinks out are refused).
    #[arg(long, env = "SPECTRAVOL_DATA_DIR")]
    pub data_dir: Option<PathBuf>,
    #[command(flatten)]
    pub limits: LimitArgs,
}

#[derive(Debug, Clone, Args)]
pub struct RenderArgs {
    /// Scene file: the JSON body of POST /api/v1/render.
    pub scene: PathBuf,
    /// Output file: PNG, or what the scene's `format` asks for (jpeg, webp).
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub limits: LimitArgs,
}

/// Resource limits, each settable by flag or environment variable.
#[derive(Debug, Clone, Args)]
pub struct LimitArgs {
    /// Maximum image width in pixels.
    #[arg(long, env = "SPECTRAVOL_MAX_WIDTH", default_value_t = 4096)]
    pub max_width: u32,
    /// Maximum image height in pixels.
    #[arg(long, env = "SPECTRAVOL_MAX_HEIGHT", default_value_t = 4096)]
    pub max_height: u32,
    /// Maximum pixels per image (width x height).
    #[arg(long, env = "SPECTRAVOL_MAX_PIXELS", default_value_t = 16 * 1024 * 1024)]
    pub max_pixels: u64,
    /// Maximum raw voxel upload in bytes.
    #[arg(long, env = "SPECTRAVOL_MAX_UPLOAD_BYTES", default_value_t = 1 << 30)]
    pub max_upload_bytes: u64,
    /// Maximum JSON request body in bytes.
    #[arg(long, env = "SPECTRAVOL_MAX_JSON_BYTES", default_value_t = 1 << 20)]
    pub max_json_bytes: usize,
    /// Maximum voxels along one axis of a dataset.
    #[arg(long, env = "SPECTRAVOL_MAX_DIM", default_value_t = 2048)]
    pub max_dim: u32,
    /// Maximum ray-marching steps per ray (bounds volume diagonal / step).
    #[arg(long = "max-steps", env = "SPECTRAVOL_MAX_STEPS", default_value_t = 16384)]
    pub max_steps_per_ray: u32,
    /// Render jobs that may wait behind the running one; a full queue answers 503.
    #[arg(long, env = "SPECTRAVOL_QUEUE_DEPTH", default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..))]
    pub queue_depth: u32,
    /// Per-request timeout in seconds for renders and other JSON routes.
    #[arg(long, env = "SPECTRAVOL_REQUEST_TIMEOUT_S", default_value_t = 60.0)]
    pub request_timeout_s: f64,
    /// Timeout in seconds for a dataset upload (large bodies take longer).
    #[arg(long, env = "SPECTRAVOL_UPLOAD_TIMEOUT_S", default_value_t = 600.0)]
    pub upload_timeout_s: f64,
    /// Requests handled at once; more are shed with 503.
    #[arg(long, env = "SPECTRAVOL_MAX_CONCURRENCY", default_value_t = 64)]
    pub max_concurrency: usize,
    /// Memory budget in MiB for resident datasets, applied to host memory and, separately, to GPU memory (least
    /// recently used datasets are evicted beyond it; built-ins are regenerated when needed again).
    #[arg(long, env = "SPECTRAVOL_MEMORY_BUDGET_MIB", default_value_t = 4096)]
    pub memory_budget_mib: u64,
    /// Bytes of encoded frames kept to answer identical render requests without rendering (least recently used
    /// frames go first; a dataset's frames go when it is deleted or evicted); 0 disables the cache (ETags and
    /// 304 Not Modified still work).
    #[arg(long, env = "SPECTRAVOL_FRAME_CACHE_BYTES", default_value_t = 64 << 20)]
    pub frame_cache_bytes: u64,
}

impl Default for LimitArgs {
    fn default() -> Self {
        LimitArgs::from(Limits::default())
    }
}

/// Explicit limits that every request is checked against.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    pub max_width: u32,
    pub max_height: u32,
    pub max_pixels: u64,
    pub max_upload_bytes: u64,
    pub max_json_bytes: usize,
    pub max_dim: u32,
    pub max_steps_per_ray: u32,
    /// At least 1.
    pub queue_depth: usize,
    pub request_timeout: Duration,
    pub upload_timeout: Duration,
    pub max_concurrency: usize,
    pub memory_budget_bytes: u64,
    /// 0: no frame cache.
    pub frame_cache_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_width: 4096,
            max_height: 4096,
            max_pixels: 16 * 1024 * 1024,
            max_upload_bytes: 1 << 30,
            max_json_bytes: 1 << 20,
            max_dim: 2048,
            max_steps_per_ray: 16384,
            queue_depth: 8,
            request_timeout: Duration::from_secs(60),
            upload_timeout: Duration::from_secs(600),
            max_concurrency: 64,
            memory_budget_bytes: 4096 << 20,
            frame_cache_bytes: 64 << 20,
        }
    }
}

impl From<Limits> for LimitArgs {
    fn from(l: Limits) -> Self {
        LimitArgs {
            max_width: l.max_width,
            max_height: l.max_height,
            max_pixels: l.max_pixels,
            max_upload_bytes: l.max_upload_bytes,
            max_json_bytes: l.max_json_bytes,
            max_dim: l.max_dim,
            max_steps_per_ray: l.max_steps_per_ray,
            queue_depth: l.queue_depth as u32,
            request_timeout_s: l.request_timeout.as_secs_f64(),
            upload_timeout_s: l.upload_timeout.as_secs_f64(),
            max_concurrency: l.max_concurrency,
            memory_budget_mib: l.memory_budget_bytes >> 20,
            frame_cache_bytes: l.frame_cache_bytes,
        }
    }
}

impl LimitArgs {
    /// Converts to [`Limits`], rejecting values that would make the service unusable.
    pub fn to_limits(&self) -> Result<Limits, String> {
        let secs = |name: &str, s: f64| {
            if s.is_finite() && s > 0.0 && s < 1e7 {
                Ok(Duration::from_secs_f64(s))
            } else {
                Err(format!("{name} must be a positive number of seconds"))
            }
        };
        let nonzero = |name: &str, v: u64| {
            if v == 0 {
                Err(format!("{name} must be > 0"))
            } else {
                Ok(())
            }
        };
        nonzero("max-width", self.max_width.into())?;
        nonzero("max-height", self.max_height.into())?;
        nonzero("max-pixels", self.max_pixels)?;
        nonzero("max-dim", self.max_dim.into())?;
        nonzero("max-steps", self.max_steps_per_ray.into())?;
        nonzero("queue-depth", self.queue_depth.into())?;
        nonzero("max-concurrency", self.max_concurrency as u64)?;
        Ok(Limits {
            max_width: self.max_width,
            max_height: self.max_height,
            max_pixels: self.max_pixels,
            max_upload_bytes: self.max_upload_bytes,
            max_json_bytes: self.max_json_bytes,
            max_dim: self.max_dim,
            max_steps_per_ray: self.max_steps_per_ray,
            queue_depth: self.queue_depth as usize,
            request_timeout: secs("request-timeout-s", self.request_timeout_s)?,
            upload_timeout: secs("upload-timeout-s", self.upload_timeout_s)?,
            max_concurrency: self.max_concurrency,
            memory_budget_bytes: self.memory_budget_mib.saturating_mul(1 << 20),
            frame_cache_bytes: self.frame_cache_bytes,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn defaults_round_trip() {
        let cli = Cli::try_parse_from(["spectravol", "serve"]).unwrap();
        let Command::Serve(args) = cli.command else {
            panic!("expected serve")
        };
        assert_eq!(args.limits.to_limits().unwrap(), Limits::default());
        assert_eq!(args.addr.to_string(), "127.0.0.1:8080");
    }

    #[test]
    fn flags_parse() {
        let cli = Cli::try_parse_from(["spectravol", "serve", "--addr", "0.0.0.0:9000", "--queue-depth", "2"]).unwrap();
        let Command::Serve(args) = cli.command else {
            panic!("expected serve")
        };
        assert_eq!(args.limits.queue_depth, 2);
        let cli = Cli::try_parse_from(["spectravol", "serve", "--frame-cache-bytes", "0"]).unwrap();
        let Command::Serve(args) = cli.command else {
            panic!("expected serve")
        };
        assert_eq!(args.limits.to_limits().unwrap().frame_cache_bytes, 0);
        assert!(Cli::try_parse_from(["spectravol", "serve", "--queue-depth", "0"]).is_err());
        let cli = Cli::try_parse_from(["spectravol", "render", "scene.json", "-o", "out.png"]).unwrap();
        assert!(matches!(cli.command, Command::Render(_)));
    }
}
