//! Headless instance, adapter choice, device, error capture and bounded polling.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::GpuError;

/// How to pick an adapter. [`GpuConfig::from_env`] follows wgpu's variables: `WGPU_BACKEND` (comma list such as
/// `vulkan`, `gl`), `WGPU_ADAPTER_NAME` (case-insensitive substring; lavapipe's name contains "llvmpipe") and
/// `WGPU_POWER_PREF` (`low`, `high`, `none`).
#[derive(Debug, Clone)]
pub struct GpuConfig {
    pub backends: wgpu::Backends,
    pub adapter_name: Option<String>,
    pub power_preference: wgpu::PowerPreference,
    /// Longest wait for one submission or buffer mapping before giving up with [`GpuError::Timeout`].
    pub poll_timeout: Duration,
}

impl Default for GpuConfig {
    fn default() -> Self {
        Self {
            backends: wgpu::Backends::VULKAN | wgpu::Backends::GL,
            adapter_name: None,
            power_preference: wgpu::PowerPreference::HighPerformance,
            poll_timeout: Duration::from_secs(60),
        }
    }
}

impl GpuConfig {
    pub fn from_env() -> Self {
        let d = Self::default();
        Self {
            backends: wgpu::Backends::from_env().unwrap_or(d.backends),
            adapter_name: std::env::var("WGPU_ADAPTER_NAME").ok().filter(|s| !s.trim().is_empty()),
            power_preference: wgpu::PowerPreference::from_env().unwrap_or(d.power_preference),
            poll_timeout: d.poll_timeout,
        }
    }
}

/// What /health reports about the adapter.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub driver_info: String,
}

/// First Mesa release whose lavapipe neither leaks per frame nor is 1.5x slower than today's (bookworm's 22.3 leaks
/// about 640 KiB a frame in this service).
pub const FIRST_GOOD_LAVAPIPE_MESA: u32 = 25;

/// The major version in a Mesa driver string such as "Mesa 25.0.7-2~bpo12+1 (LLVM 19.1.4)".
pub fn mesa_major(driver_info: &str) -> Option<u32> {
    let rest = &driver_info[driver_info.find("Mesa ")? + 5..];
    rest.split(|c: char| !c.is_ascii_digit()).next()?.parse().ok()
}

impl AdapterSummary {
    /// A software adapter (lavapipe, SwiftShader, WARP): the GPU path then runs on the CPU's cores.
    pub fn is_software(&self) -> bool {
        self.device_type == "Cpu"
    }

    /// What an operator should know about this adapter: a lavapipe older than Mesa 25 leaks memory on every frame.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(major) = mesa_major(&self.driver_info) {
            if self.is_software() && major < FIRST_GOOD_LAVAPIPE_MESA {
                out.push(format!(
                    "{} from Mesa {major} leaks about 640 KiB per frame and is 1.5x slower than Mesa \
                     {FIRST_GOOD_LAVAPIPE_MESA}; install mesa-vulkan-drivers >= {FIRST_GOOD_LAVAPIPE_MESA} (on Debian \
                     bookworm from bookworm-backports)",
                    self.name
                ));
            }
        }
        out
    }

    fn from_info(info: &wgpu::AdapterInfo) -> Self {
        Self {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
        }
    }
}

/// Instance, adapter, device and queue. Dropping it releases the device; after a loss, build a new one.
pub struct GpuContext {
    pub instance: wgpu::Instance,
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    info: AdapterSummary,
    lost: Arc<AtomicBool>,
    lost_reason: Arc<Mutex<Option<String>>>,
    uncaptured: Arc<Mutex<Option<String>>>,
    poll_timeout: Duration,
}

/// All adapters visible through `backends`, as summaries (for diagnostics and tests).
pub fn list_adapters(backends: wgpu::Backends) -> Vec<AdapterSummary> {
    let instance = make_instance(backends);
    pollster::block_on(instance.enumerate_adapters(backends))
        .iter()
        .map(|a| AdapterSummary::from_info(&a.get_info()))
        .collect()
}

fn make_instance(backends: wgpu::Backends) -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    // No validation layers by default (they are not installed and slow lavapipe down); WGPU_DEBUG etc. still apply.
    desc.flags = wgpu::InstanceFlags::empty().with_env();
    wgpu::Instance::new(desc)
}

fn type_rank(t: wgpu::DeviceType, pref: wgpu::PowerPreference) -> u32 {
    use wgpu::DeviceType as D;
    match pref {
        wgpu::PowerPreference::LowPower => match t {
            D::IntegratedGpu => 0,
            D::DiscreteGpu => 1,
            D::VirtualGpu => 2,
            D::Cpu => 3,
            D::Other => 4,
        },
        wgpu::PowerPreference::HighPerformance => match t {
            D::DiscreteGpu => 0,
            D::IntegratedGpu => 1,
            D::VirtualGpu => 2,
            D::Cpu => 3,
            D::Other => 4,
        },
        // No preference: enumeration order decides.
        wgpu::PowerPreference::None => 0,
    }
}

impl GpuContext {
    pub fn new(config: &GpuConfig) -> Result<GpuContext, GpuError> {
        let instance = make_instance(config.backends);
        let adapters = pollster::block_on(instance.enumerate_adapters(config.backends));
        let available: Vec<String> = adapters
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({:?})", i.name, i.backend)
            })
            .collect();
        let wanted = config.adapter_name.as_ref().map(|s| s.to_lowercase());
        let mut candidates: Vec<wgpu::Adapter> = adapters
            .into_iter()
            .filter(|a| {
                wanted
                    .as_ref()
                    .is_none_or(|w| a.get_info().name.to_lowercase().contains(w.as_str()))
            })
            .collect();
        // Stable sort keeps enumeration order among equals.
        candidates.sort_by_key(|a| type_rank(a.get_info().device_type, config.power_preference));
        let adapter = candidates.into_iter().next().ok_or_else(|| GpuError::NoAdapter {
            wanted: config.adapter_name.clone().unwrap_or_else(|| "any".into()),
            backends: format!("{:?}", config.backends),
            available: available.join(", "),
        })?;
        let info = AdapterSummary::from_info(&adapter.get_info());

        // Optional features used for better volume formats, requested only where offered.
        let optional = wgpu::Features::TEXTURE_FORMAT_16BIT_NORM | wgpu::Features::FLOAT32_FILTERABLE;
        let desc = wgpu::DeviceDescriptor {
            label: Some("spectravol"),
            required_features: adapter.features() & optional,
            // The adapter's own limits: wgpu's defaults cap 3D textures at 2048 and buffers at 256 MiB.
            required_limits: adapter.limits(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::MemoryUsage,
            trace: wgpu::Trace::Off,
        };
        let (device, queue) =
            pollster::block_on(adapter.request_device(&desc)).map_err(|e| GpuError::RequestDevice(e.to_string()))?;

        let lost = Arc::new(AtomicBool::new(false));
        let lost_reason = Arc::new(Mutex::new(None));
        {
            let lost = lost.clone();
            let lost_reason = lost_reason.clone();
            device.set_device_lost_callback(move |reason, msg| {
                lost.store(true, Ordering::SeqCst);
                if let Ok(mut r) = lost_reason.lock() {
                    *r = Some(format!("{reason:?}: {msg}"));
                }
            });
        }
        let uncaptured = Arc::new(Mutex::new(None));
        {
            let uncaptured = uncaptured.clone();
            // Without a handler wgpu panics on errors outside scopes; keep the first one for the next check.
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                if let Ok(mut u) = uncaptured.lock() {
                    if u.is_none() {
                        *u = Some(e.to_string());
                    }
                }
            }));
        }
        Ok(GpuContext {
            instance,
            adapter,
            device,
            queue,
            info,
            lost,
            lost_reason,
            uncaptured,
            poll_timeout: config.poll_timeout,
        })
    }

    pub fn adapter_info(&self) -> &AdapterSummary {
        &self.info
    }

    pub fn is_lost(&self) -> bool {
        self.lost.load(Ordering::SeqCst)
    }

    pub fn poll_timeout(&self) -> Duration {
        self.poll_timeout
    }

    /// Fails if the device is lost or an error escaped the error scopes since the last check.
    pub fn check_health(&self) -> Result<(), GpuError> {
        if self.is_lost() {
            let reason = self.lost_reason.lock().ok().and_then(|r| r.clone()).unwrap_or_default();
            return Err(GpuError::DeviceLost(reason));
        }
        if let Some(msg) = self.uncaptured.lock().ok().and_then(|mut u| u.take()) {
            return Err(GpuError::Uncaptured(msg));
        }
        Ok(())
    }

    /// Runs `f` inside OutOfMemory and Validation error scopes and turns what they caught into errors.
    pub fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T, GpuError> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        // Pop in reverse order of pushing.
        let v = pollster::block_on(validation.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = o {
            return Err(GpuError::OutOfMemory(format!("{what}: {e}")));
        }
        if let Some(e) = v {
            return Err(GpuError::Validation(format!("{what}: {e}")));
        }
        self.check_health()?;
        Ok(out)
    }

    /// Waits for `submission` (or, with `None`, for all work) with a deadline; never blocks forever.
    pub fn wait(&self, submission: Option<wgpu::SubmissionIndex>) -> Result<(), GpuError> {
        let deadline = Instant::now() + self.poll_timeout;
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Err(GpuError::Timeout(self.poll_timeout));
            }
            // Short slices so a device loss is noticed while waiting.
            let slice = (deadline - now).min(Duration::from_millis(250));
            match self.device.poll(wgpu::PollType::Wait {
                submission_index: submission.clone(),
                timeout: Some(slice),
            }) {
                Ok(_) => return self.check_health(),
                Err(wgpu::PollError::Timeout) => self.check_health()?,
                Err(e) => return Err(GpuError::Poll(e.to_string())),
            }
        }
    }

    /// Polls until `done()` holds (e.g. a map callback fired), with the same deadline rule as [`Self::wait`].
    pub fn wait_until(&self, mut done: impl FnMut() -> bool) -> Result<(), GpuError> {
        let deadline = Instant::now() + self.poll_timeout;
        while !done() {
            let now = Instant::now();
            if now >= deadline {
                return Err(GpuError::Timeout(self.poll_timeout));
            }
            let slice = (deadline - now).min(Duration::from_millis(50));
            match self.device.poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: Some(slice),
            }) {
                Ok(_) | Err(wgpu::PollError::Timeout) => self.check_health()?,
                Err(e) => return Err(GpuError::Poll(e.to_string())),
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod mesa_tests {
    use super::*;

    fn summary(device_type: &str, driver_info: &str) -> AdapterSummary {
        AdapterSummary {
            name: "llvmpipe (LLVM 15.0.6, 256 bits)".into(),
            backend: "Vulkan".into(),
            device_type: device_type.into(),
            driver: "llvmpipe".into(),
            driver_info: driver_info.into(),
        }
    }

    #[test]
    fn mesa_versions_are_read_from_driver_strings() {
        assert_eq!(mesa_major("Mesa 25.0.7-2~bpo12+1 (LLVM 19.1.4)"), Some(25));
        assert_eq!(mesa_major("Mesa 22.3.6 (LLVM 15.0.6)"), Some(22));
        assert_eq!(mesa_major("NVIDIA 550.54"), None);
        assert_eq!(mesa_major("Mesa "), None);
    }

    #[test]
    fn a_leaking_lavapipe_is_warned_about() {
        assert_eq!(summary("Cpu", "Mesa 22.3.6 (LLVM 15.0.6)").warnings().len(), 1);
        assert!(summary("Cpu", "Mesa 25.0.7-2~bpo12+1").warnings().is_empty());
        assert!(summary("DiscreteGpu", "Mesa 22.3.6").warnings().is_empty());
        assert!(summary("Cpu", "SwiftShader").warnings().is_empty());
        assert!(summary("Cpu", "x").is_software() && !summary("IntegratedGpu", "x").is_software());
    }
}
