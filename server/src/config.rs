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
    /// Check a running service: GET its readiness (or any health) URL; exit status 0 on a 2xx answer, 1 otherwise
    /// (for a container's HEALTHCHECK; needs no curl).
    Health(HealthArgs),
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
    /// Directory that makes uploads durable (created if missing): each upload is written there (temporary file,
    /// fsync, rename) before its 201, gets an unguessable id (`ds-` and 32 hex digits), is read again after an
    /// eviction and is indexed at the next start. Several servers may share one; each finds the others' uploads by
    /// id. Without it uploads live in memory only (ids `ds-1`, `ds-2`, ... and lost on eviction and restart).
    #[arg(long, env = "SPECTRAVOL_STORE_DIR")]
    pub store_dir: Option<PathBuf>,
    /// Name sent in every response's `X-Served-By` header (which replica answered behind a router); the host
    /// name when not given, none when empty.
    #[arg(long, env = "SPECTRAVOL_SERVED_BY")]
    pub served_by: Option<String>,
    #[command(flatten)]
    pub limits: LimitArgs,
    #[command(flatten)]
    pub connections: ConnectionArgs,
    #[command(flatten)]
    pub access: AccessArgs,
}

/// Who may use the API (`serve` only), each settable by flag or environment variable.
#[derive(Debug, Clone, Default, Args)]
pub struct AccessArgs {
    /// A bearer token that uploads and deletions (and, with --token-for-renders, renders) must send as
    /// `Authorization: Bearer <token>` (401 otherwise); at least 16 printable characters. Repeatable; the
    /// environment variable takes a comma-separated list. Without any token uploads and deletions are open to whoever
    /// reaches the port.
    #[arg(
        long = "token",
        env = "SPECTRAVOL_TOKEN",
        value_delimiter = ',',
        hide_env_values = true
    )]
    pub tokens: Vec<String>,
    /// A file of tokens, one per line (blank lines and `#` comments skipped), accepted like --token.
    #[arg(long, env = "SPECTRAVOL_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// Renders need a token too (GET and POST /api/v1/render, POST /api/v1/datasets/{id}/render).
    #[arg(long, env = "SPECTRAVOL_TOKEN_FOR_RENDERS")]
    pub token_for_renders: bool,
    /// Host names the server may be reached by (the `Host` header, port ignored; `.example.org` also allows the
    /// names below it, `*` every name), besides `localhost`, `*.localhost` and IP addresses, which are always
    /// allowed. Any other `Host` is 403 `host_not_allowed`, which stops DNS rebinding. /health* and /metrics are
    /// not checked. Comma-separated.
    #[arg(long, env = "SPECTRAVOL_ALLOWED_HOSTS", value_delimiter = ',')]
    pub allowed_hosts: Vec<String>,
    /// Origins (`https://viewer.example.org`, or `*`) whose pages may call the API from a browser (CORS). None by
    /// default: no CORS headers are sent, and a browser's cross-site request to /api/ (`Sec-Fetch-Site:
    /// cross-site`: another site's form, <img> or fetch) is 403 `cross_site_request`. Comma-separated.
    #[arg(long, env = "SPECTRAVOL_CORS_ORIGINS", value_delimiter = ',')]
    pub cors_origins: Vec<String>,
}

impl AccessArgs {
    /// The access rules; reads the token file.
    pub fn to_policy(&self) -> Result<crate::api::access::AccessPolicy, String> {
        crate::api::access::AccessPolicy::new(
            self.tokens.clone(),
            self.token_file.as_deref(),
            self.token_for_renders,
            &self.allowed_hosts,
            &self.cors_origins,
        )
    }
}

/// Limits on connections (`serve` only), each settable by flag or environment variable.
#[derive(Debug, Clone, Args)]
pub struct ConnectionArgs {
    /// Seconds a client has to send a request's head (request line and headers): from the connection's accept for
    /// its first request, from the first byte for later ones. A connection that takes longer is closed.
    #[arg(long, env = "SPECTRAVOL_HEADER_READ_TIMEOUT_S", default_value_t = 10.0)]
    pub header_read_timeout_s: f64,
    /// Seconds a keep-alive connection may wait for its next request, or a response make no progress because the
    /// client stopped reading, before the connection is closed.
    #[arg(long, env = "SPECTRAVOL_IDLE_TIMEOUT_S", default_value_t = 30.0)]
    pub idle_timeout_s: f64,
    /// Open connections at most; further ones wait in the listen backlog until one closes.
    #[arg(long, env = "SPECTRAVOL_MAX_CONNECTIONS", default_value_t = 512)]
    pub max_connections: usize,
    /// Seconds graceful shutdown (SIGTERM, Ctrl-C) waits for requests in flight before it closes the connections
    /// left and exits.
    #[arg(long, env = "SPECTRAVOL_SHUTDOWN_TIMEOUT_S", default_value_t = 10.0)]
    pub shutdown_timeout_s: f64,
}

impl Default for ConnectionArgs {
    fn default() -> Self {
        ConnectionArgs::from(ConnectionLimits::default())
    }
}

/// Explicit limits of the connection layer ([`crate::serve::serve`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConnectionLimits {
    pub header_read_timeout: Duration,
    pub idle_timeout: Duration,
    /// At least 1.
    pub max_connections: usize,
    pub shutdown_timeout: Duration,
}

impl Default for ConnectionLimits {
    fn default() -> Self {
        ConnectionLimits {
            header_read_timeout: Duration::from_secs(10),
            idle_timeout: Duration::from_secs(30),
            max_connections: 512,
            shutdown_timeout: Duration::from_secs(10),
        }
    }
}

impl From<ConnectionLimits> for ConnectionArgs {
    fn from(l: ConnectionLimits) -> Self {
        ConnectionArgs {
            header_read_timeout_s: l.header_read_timeout.as_secs_f64(),
            idle_timeout_s: l.idle_timeout.as_secs_f64(),
            max_connections: l.max_connections,
            shutdown_timeout_s: l.shutdown_timeout.as_secs_f64(),
        }
    }
}

impl ConnectionArgs {
    /// Converts to [`ConnectionLimits`], rejecting values that would make the service unusable.
    pub fn to_limits(&self) -> Result<ConnectionLimits, String> {
        if self.max_connections == 0 {
            return Err("max-connections must be > 0".into());
        }
        Ok(ConnectionLimits {
            header_read_timeout: seconds("header-read-timeout-s", self.header_read_timeout_s)?,
            idle_timeout: seconds("idle-timeout-s", self.idle_timeout_s)?,
            max_connections: self.max_connections,
            shutdown_timeout: seconds("shutdown-timeout-s", self.shutdown_timeout_s)?,
        })
    }
}

/// The default `--served-by`: the host name (a container's is its id or its `hostname:`), else `spectravol`.
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "spectravol".into())
}

/// A positive, finite number of seconds (below 1e7) as a duration.
fn seconds(name: &str, s: f64) -> Result<Duration, String> {
    if s.is_finite() && s > 0.0 && s < 1e7 {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(format!("{name} must be a positive number of seconds"))
    }
}

#[derive(Debug, Clone, Args)]
pub struct HealthArgs {
    /// URL to GET (http only): a 2xx answer within the timeout is healthy.
    #[arg(
        long,
        env = "SPECTRAVOL_HEALTH_URL",
        default_value = "http://127.0.0.1:8080/health/ready"
    )]
    pub url: String,
    /// Seconds to wait for the answer, connecting included.
    #[arg(long, env = "SPECTRAVOL_HEALTH_TIMEOUT_S", default_value_t = 3.0)]
    pub timeout_s: f64,
}

impl HealthArgs {
    pub fn timeout(&self) -> Result<Duration, String> {
        seconds("timeout-s", self.timeout_s)
    }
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
    /// Maximum ray-marching steps per ray (volume diagonal / step): a request needing more is refused with a 422
    /// naming `step`, and the renderers stop rays there.
    #[arg(long = "max-steps", env = "SPECTRAVOL_MAX_STEPS", default_value_t = 16384)]
    pub max_steps_per_ray: u32,
    /// Largest estimated cost of one render, in band-samples: width x height x steps across the volume x bands
    /// (1 in rgba) x (1 + max_reflections) in spectral_refractive x 10 there with dispersion_tolerance 0. A request
    /// over it is refused before queueing with a 422 `render_too_expensive` naming the field that drives the cost.
    /// The default admits a 4096x4096 RGBA frame or a 1024x1024 refractive one with 31 bands, and refuses a
    /// 4096x4096 refractive one with 64 bands and exact dispersion.
    #[arg(long, env = "SPECTRAVOL_MAX_RENDER_COST", default_value_t = DEFAULT_MAX_RENDER_COST)]
    pub max_render_cost: u64,
    /// Render jobs that may wait behind the running one; a full queue answers 503.
    #[arg(long, env = "SPECTRAVOL_QUEUE_DEPTH", default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..))]
    pub queue_depth: u32,
    /// Per-request timeout in seconds for renders and other JSON routes.
    #[arg(long, env = "SPECTRAVOL_REQUEST_TIMEOUT_S", default_value_t = 60.0)]
    pub request_timeout_s: f64,
    /// Timeout in seconds for a dataset upload (large bodies take longer); an upload that times out stores nothing.
    #[arg(long, env = "SPECTRAVOL_UPLOAD_TIMEOUT_S", default_value_t = 600.0)]
    pub upload_timeout_s: f64,
    /// Requests handled at once, uploads and health checks apart; more are shed with 503.
    #[arg(long, env = "SPECTRAVOL_MAX_CONCURRENCY", default_value_t = 64)]
    pub max_concurrency: usize,
    /// Dataset uploads handled at once (a bound of their own, so slow upload bodies cannot take the permits of
    /// renders); more are shed with 503.
    #[arg(long, env = "SPECTRAVOL_MAX_UPLOAD_CONCURRENCY", default_value_t = 4)]
    pub max_upload_concurrency: usize,
    /// Memory budget in MiB for resident datasets, applied to host memory and, separately, to GPU memory (least
    /// recently used datasets are evicted beyond it; built-ins are regenerated when needed again). Each renderer
    /// keeps its derived data (precomputed gradients, packed central differences) within it too.
    #[arg(long, env = "SPECTRAVOL_MEMORY_BUDGET_MIB", default_value_t = 4096)]
    pub memory_budget_mib: u64,
    /// Uploaded datasets held at most (uploads in progress included; built-ins and --data-dir files do not count);
    /// more are refused with 507 `too_many_datasets`.
    #[arg(long, env = "SPECTRAVOL_MAX_DATASETS", default_value_t = 1000)]
    pub max_datasets: usize,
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

/// The default `--max-render-cost`: 10^12 band-samples.
pub const DEFAULT_MAX_RENDER_COST: u64 = 1_000_000_000_000;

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
    /// Largest estimated render cost in band-samples ([`crate::service::job::RenderCost`]); at least 1.
    pub max_render_cost: u64,
    /// At least 1.
    pub queue_depth: usize,
    pub request_timeout: Duration,
    pub upload_timeout: Duration,
    /// Requests in flight apart from uploads and `/health`.
    pub max_concurrency: usize,
    /// Uploads in flight.
    pub max_upload_concurrency: usize,
    pub memory_budget_bytes: u64,
    /// Uploaded datasets at most; at least 1.
    pub max_datasets: usize,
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
            max_render_cost: DEFAULT_MAX_RENDER_COST,
            queue_depth: 8,
            request_timeout: Duration::from_secs(60),
            upload_timeout: Duration::from_secs(600),
            max_concurrency: 64,
            max_upload_concurrency: 4,
            memory_budget_bytes: 4096 << 20,
            max_datasets: 1000,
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
            max_render_cost: l.max_render_cost,
            queue_depth: l.queue_depth as u32,
            request_timeout_s: l.request_timeout.as_secs_f64(),
            upload_timeout_s: l.upload_timeout.as_secs_f64(),
            max_concurrency: l.max_concurrency,
            max_upload_concurrency: l.max_upload_concurrency,
            memory_budget_mib: l.memory_budget_bytes >> 20,
            max_datasets: l.max_datasets,
            frame_cache_bytes: l.frame_cache_bytes,
        }
    }
}

impl LimitArgs {
    /// Converts to [`Limits`], rejecting values that would make the service unusable.
    pub fn to_limits(&self) -> Result<Limits, String> {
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
        nonzero("max-render-cost", self.max_render_cost)?;
        nonzero("max-datasets", self.max_datasets as u64)?;
        nonzero("queue-depth", self.queue_depth.into())?;
        nonzero("max-concurrency", self.max_concurrency as u64)?;
        nonzero("max-upload-concurrency", self.max_upload_concurrency as u64)?;
        Ok(Limits {
            max_width: self.max_width,
            max_height: self.max_height,
            max_pixels: self.max_pixels,
            max_upload_bytes: self.max_upload_bytes,
            max_json_bytes: self.max_json_bytes,
            max_dim: self.max_dim,
            max_steps_per_ray: self.max_steps_per_ray,
            max_render_cost: self.max_render_cost,
            queue_depth: self.queue_depth as usize,
            request_timeout: seconds("request-timeout-s", self.request_timeout_s)?,
            upload_timeout: seconds("upload-timeout-s", self.upload_timeout_s)?,
            max_concurrency: self.max_concurrency,
            max_upload_concurrency: self.max_upload_concurrency,
            memory_budget_bytes: self.memory_budget_mib.saturating_mul(1 << 20),
            max_datasets: self.max_datasets,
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
        assert_eq!(args.connections.to_limits().unwrap(), ConnectionLimits::default());
        assert_eq!(args.addr.to_string(), "127.0.0.1:8080");
    }

    #[test]
    fn connection_flags_parse_and_are_checked() {
        let cli = Cli::try_parse_from([
            "spectravol",
            "serve",
            "--header-read-timeout-s",
            "2.5",
            "--idle-timeout-s",
            "7",
            "--max-connections",
            "3",
            "--shutdown-timeout-s",
            "1",
            "--max-upload-concurrency",
            "2",
        ])
        .unwrap();
        let Command::Serve(args) = cli.command else {
            panic!("expected serve")
        };
        let c = args.connections.to_limits().unwrap();
        assert_eq!(c.header_read_timeout, Duration::from_millis(2500));
        assert_eq!(c.idle_timeout, Duration::from_secs(7));
        assert_eq!((c.max_connections, c.shutdown_timeout), (3, Duration::from_secs(1)));
        assert_eq!(args.limits.to_limits().unwrap().max_upload_concurrency, 2);
        for bad in [
            ["--max-connections", "0"],
            ["--header-read-timeout-s", "0"],
            ["--idle-timeout-s", "inf"],
            ["--shutdown-timeout-s", "-1"],
        ] {
            let cli = Cli::try_parse_from([
                "spectravol".to_string(),
                "serve".into(),
                format!("{}={}", bad[0], bad[1]),
            ])
            .unwrap();
            let Command::Serve(args) = cli.command else {
                panic!("expected serve")
            };
            assert!(args.connections.to_limits().is_err(), "{bad:?}");
        }
        // `--help` documents each with its default and environment variable.
        let help = Cli::try_parse_from(["spectravol", "serve", "--help"])
            .unwrap_err()
            .to_string();
        for (flag, env, default) in [
            ("--header-read-timeout-s", "SPECTRAVOL_HEADER_READ_TIMEOUT_S", "10"),
            ("--idle-timeout-s", "SPECTRAVOL_IDLE_TIMEOUT_S", "30"),
            ("--max-connections", "SPECTRAVOL_MAX_CONNECTIONS", "512"),
            ("--shutdown-timeout-s", "SPECTRAVOL_SHUTDOWN_TIMEOUT_S", "10"),
            ("--max-upload-concurrency", "SPECTRAVOL_MAX_UPLOAD_CONCURRENCY", "4"),
            ("--max-render-cost", "SPECTRAVOL_MAX_RENDER_COST", "1000000000000"),
            ("--max-datasets", "SPECTRAVOL_MAX_DATASETS", "1000"),
        ] {
            let at = help.find(flag).unwrap_or_else(|| panic!("{flag} missing from --help"));
            let entry = &help[at..];
            let entry = &entry[..entry.find("\n\n").unwrap_or(entry.len())];
            assert!(entry.contains(&format!("[env: {env}=")), "{entry}");
            assert!(entry.contains(&format!("[default: {default}]")), "{entry}");
        }
        for flag in ["--max-upload-concurrency", "--max-render-cost", "--max-datasets"] {
            let cli = Cli::try_parse_from(["spectravol", "serve", flag, "0"]).unwrap();
            let Command::Serve(args) = cli.command else {
                panic!("expected serve")
            };
            assert!(args.limits.to_limits().is_err(), "{flag} 0");
        }
        let cli = Cli::try_parse_from(["spectravol", "serve", "--max-render-cost", "5000"]).unwrap();
        let Command::Serve(args) = cli.command else {
            panic!("expected serve")
        };
        assert_eq!(args.limits.to_limits().unwrap().max_render_cost, 5000);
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
        let cli = Cli::try_parse_from(["spectravol", "serve", "--store-dir", "/s", "--served-by", "r1"]).unwrap();
        let Command::Serve(args) = cli.command else {
            panic!("expected serve")
        };
        assert_eq!(args.store_dir.as_deref(), Some(std::path::Path::new("/s")));
        assert_eq!(args.served_by.as_deref(), Some("r1"));
    }

    #[test]
    fn access_flags_parse_and_are_documented() {
        let cli = Cli::try_parse_from([
            "spectravol",
            "serve",
            "--token",
            "0123456789abcdef-one",
            "--token",
            "0123456789abcdef-two",
            "--token-for-renders",
            "--allowed-hosts",
            "a.example,.b.example",
            "--cors-origins",
            "https://c.example",
        ])
        .unwrap();
        let Command::Serve(args) = cli.command else {
            panic!("expected serve")
        };
        assert_eq!(args.access.tokens.len(), 2);
        assert_eq!(args.access.allowed_hosts, vec!["a.example", ".b.example"]);
        let policy = args.access.to_policy().unwrap();
        assert!(policy.has_tokens() && policy.token_for_renders);
        assert!(policy.host_allowed("x.b.example") && !policy.host_allowed("c.example"));
        assert!(policy.cors_layer().is_some());
        let cli = Cli::try_parse_from(["spectravol", "serve"]).unwrap();
        let Command::Serve(args) = cli.command else {
            panic!("expected serve")
        };
        let default = args.access.to_policy().unwrap();
        assert!(!default.has_tokens() && default.cors_layer().is_none());
        let help = Cli::try_parse_from(["spectravol", "serve", "--help"])
            .unwrap_err()
            .to_string();
        for (flag, env) in [
            ("--token ", "SPECTRAVOL_TOKEN"),
            ("--token-file", "SPECTRAVOL_TOKEN_FILE"),
            ("--token-for-renders", "SPECTRAVOL_TOKEN_FOR_RENDERS"),
            ("--allowed-hosts", "SPECTRAVOL_ALLOWED_HOSTS"),
            ("--cors-origins", "SPECTRAVOL_CORS_ORIGINS"),
        ] {
            let at = help.find(flag).unwrap_or_else(|| panic!("{flag} missing from --help"));
            let entry = &help[at..];
            let entry = &entry[..entry.find("\n\n").unwrap_or(entry.len())];
            assert!(entry.contains(&format!("[env: {env}")), "{entry}");
        }
    }

    #[test]
    fn the_health_command_has_defaults_for_a_container() {
        let cli = Cli::try_parse_from(["spectravol", "health"]).unwrap();
        let Command::Health(args) = cli.command else {
            panic!("expected health")
        };
        assert_eq!(args.url, "http://127.0.0.1:8080/health/ready");
        assert_eq!(args.timeout().unwrap(), Duration::from_secs(3));
        let cli =
            Cli::try_parse_from(["spectravol", "health", "--url", "http://x:1/health", "--timeout-s", "0"]).unwrap();
        let Command::Health(args) = cli.command else {
            panic!("expected health")
        };
        assert!(args.timeout().is_err());
        assert!(!host_name().is_empty());
    }
}
