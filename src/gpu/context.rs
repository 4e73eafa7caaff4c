//! [`GpuContext`]: the one instance/adapter/device/queue of the process, its limits, buffer
//! helpers and readback with a timeout.

use std::collections::HashMap;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use bytemuck::Pod;
use serde::Serialize;
use wgpu::util::DeviceExt;

/// How long any wait on the device may take before it counts as hung. Generous because
/// lavapipe runs kernels on the CPU of a shared 2-core machine.
const DEVICE_WAIT_TIMEOUT: Duration = Duration::from_secs(120);

/// Errors of the GPU layer.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter of the backends tried could be opened.
    #[error(
        "no GPU adapter found (backends tried: {tried}). For software Vulkan install Mesa's lavapipe: \
         `apt-get install mesa-vulkan-drivers` (Debian/Ubuntu); WGPU_BACKEND=gl tries OpenGL"
    )]
    NoAdapter {
        /// The backends tried.
        tried: String,
    },
    /// The adapter would not open a device with the limits the kernels need.
    #[error("could not open the device on adapter {adapter}")]
    RequestDevice {
        /// The adapter's name.
        adapter: String,
        /// wgpu's error.
        #[source]
        source: wgpu::RequestDeviceError,
    },
    /// The device refused a call (a bug: a kernel's or buffer's use does not validate).
    #[error("GPU validation error in {what}")]
    Validation {
        /// The kernel or buffer, in words.
        what: String,
        /// wgpu's error.
        #[source]
        source: wgpu::Error,
    },
    /// A kernel's WGSL could not be assembled from its includes (before the device saw it).
    #[error("cannot compose the shader of {what}: {message}")]
    Shader {
        /// The kernel.
        what: String,
        /// The composer's message.
        message: String,
    },
    /// The device could not allocate a buffer.
    #[error("GPU ran out of memory in {what}")]
    OutOfMemory {
        /// What was being allocated.
        what: String,
    },
    /// Waiting for submitted work failed or took longer than the device-wait timeout.
    #[error("waiting for the GPU timed out or failed after {seconds:.0} s in {what}")]
    Hung {
        /// What was waited for.
        what: String,
        /// The device-wait timeout, seconds.
        seconds: f64,
        /// wgpu's error.
        #[source]
        source: wgpu::PollError,
    },
    /// Mapping a staging buffer for reading failed.
    #[error("reading back {what} failed")]
    Readback {
        /// What was read back.
        what: String,
        /// wgpu's error.
        #[source]
        source: wgpu::BufferAsyncError,
    },
    /// The map callback never reported within the timeout.
    #[error("reading back {what} failed: map callback never ran")]
    ReadbackLost {
        /// What was read back.
        what: String,
        /// The channel's timeout.
        #[source]
        source: std::sync::mpsc::RecvTimeoutError,
    },
    /// The mapped range of a staging buffer could not be viewed.
    #[error("reading back {what} failed")]
    MapRange {
        /// What was read back.
        what: String,
        /// wgpu's error.
        #[source]
        source: wgpu::MapRangeError,
    },
    /// A host buffer of the wrong length for an upload or readback.
    #[error("{what}: expected {expected} values, got {got}")]
    BadSize {
        /// The buffer, in words.
        what: String,
        /// Values expected.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A buffer larger than the device allows per binding.
    #[error("{what} needs {needed} bytes but the device allows {limit} bytes per binding")]
    TooLarge {
        /// The buffer, in words.
        what: String,
        /// Bytes it needs.
        needed: u64,
        /// Bytes the device allows per binding.
        limit: u64,
    },
}

/// What `mosaicnav info` prints about the adapter.
#[derive(Clone, Debug, Serialize)]
pub struct AdapterReport {
    /// The adapter's name, as the driver gives it.
    pub name: String,
    /// The graphics API in use (Vulkan, Gl, ...).
    pub backend: String,
    /// Discrete, integrated, virtual GPU or CPU (lavapipe is a CPU).
    pub device_type: String,
    /// The driver's name.
    pub driver: String,
    /// The driver's version and build, free text.
    pub driver_info: String,
    /// PCI vendor id (0 where the backend has none).
    pub vendor_id: u32,
    /// PCI device id (0 where the backend has none).
    pub device_id: u32,
    /// The limits the device was opened with.
    pub limits: LimitsReport,
}

/// The limits the device was opened with (the ones the kernels may rely on).
#[derive(Clone, Debug, Serialize)]
pub struct LimitsReport {
    /// Largest storage buffer one binding may view, bytes.
    pub max_storage_buffer_binding_size: u64,
    /// Largest buffer, bytes.
    pub max_buffer_size: u64,
    /// Workgroup shared memory, bytes.
    pub max_compute_workgroup_storage_size: u32,
    /// Most invocations in one workgroup.
    pub max_compute_invocations_per_workgroup: u32,
    /// Most workgroups along one dispatch dimension.
    pub max_compute_workgroups_per_dimension: u32,
    /// Most storage buffers one kernel may bind.
    pub max_storage_buffers_per_shader_stage: u32,
    /// Largest 2-D texture side, texels.
    pub max_texture_dimension_2d: u32,
}

/// The process's one GPU device. Made once, passed by reference to every kernel.
pub struct GpuContext {
    /// The adapter the device was opened on.
    pub adapter: wgpu::Adapter,
    /// The device every kernel and buffer is made on.
    pub device: wgpu::Device,
    /// The device's one queue: uploads and submissions.
    pub queue: wgpu::Queue,
    /// The limits the device was opened with (what the kernels may rely on).
    pub limits: wgpu::Limits,
    info: wgpu::AdapterInfo,
    /// Shader modules by their composed WGSL source: one file's entry points share one
    /// module (see [`GpuContext::shader_module`]).
    modules: Mutex<HashMap<String, wgpu::ShaderModule>>,
}

impl GpuContext {
    /// Opens the first usable adapter: Vulkan, then OpenGL (or what `WGPU_BACKEND` names).
    pub fn new() -> Result<Self, GpuError> {
        let order: Vec<wgpu::Backends> = match wgpu::Backends::from_env() {
            Some(b) => vec![b],
            None => vec![wgpu::Backends::VULKAN, wgpu::Backends::GL],
        };
        let mut tried = Vec::new();
        for backends in order {
            tried.push(format!("{backends:?}"));
            let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
            desc.backends = backends;
            desc.flags = wgpu::InstanceFlags::default().with_env();
            let instance = wgpu::Instance::new(desc);
            let options = wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: None,
                apply_limit_buckets: false,
            };
            let Ok(adapter) = pollster::block_on(instance.request_adapter(&options)) else {
                continue;
            };
            return Self::open(adapter);
        }
        Err(GpuError::NoAdapter {
            tried: tried.join(", "),
        })
    }

    fn open(adapter: wgpu::Adapter) -> Result<Self, GpuError> {
        let info = adapter.get_info();
        let limits = if info.backend == wgpu::Backend::Gl {
            wgpu::Limits::downlevel_defaults()
        } else {
            wgpu::Limits::default()
        };
        let desc = wgpu::DeviceDescriptor {
            label: Some("mosaicnav"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc)).map_err(|e| {
            GpuError::RequestDevice {
                adapter: info.name.clone(),
                source: e,
            }
        })?;
        // Errors outside an error scope would otherwise panic inside wgpu; every operation that
        // can fail runs inside a scope, so anything reaching here is logged rather than fatal.
        device.on_uncaptured_error(Arc::new(|e: wgpu::Error| {
            log::error!("uncaptured GPU error: {e}");
        }));
        Ok(Self {
            adapter,
            device,
            queue,
            limits,
            info,
            modules: Mutex::new(HashMap::new()),
        })
    }

    /// The adapter's description and the limits in use.
    pub fn report(&self) -> AdapterReport {
        let l = &self.limits;
        AdapterReport {
            name: self.info.name.clone(),
            backend: format!("{:?}", self.info.backend),
            device_type: format!("{:?}", self.info.device_type),
            driver: self.info.driver.clone(),
            driver_info: self.info.driver_info.clone(),
            vendor_id: self.info.vendor,
            device_id: self.info.device,
            limits: LimitsReport {
                max_storage_buffer_binding_size: l.max_storage_buffer_binding_size,
                max_buffer_size: l.max_buffer_size,
                max_compute_workgroup_storage_size: l.max_compute_workgroup_storage_size,
                max_compute_invocations_per_workgroup: l.max_compute_invocations_per_workgroup,
                max_compute_workgroups_per_dimension: l.max_compute_workgroups_per_dimension,
                max_storage_buffers_per_shader_stage: l.max_storage_buffers_per_shader_stage,
                max_texture_dimension_2d: l.max_texture_dimension_2d,
            },
        }
    }

    /// One line naming the adapter, for logs.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?}, driver {} {})",
            self.info.name,
            self.info.backend,
            self.info.device_type,
            self.info.driver,
            self.info.driver_info
        )
    }

    /// True for software adapters (lavapipe, llvmpipe), whose timings measure the CPU.
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// The module of `source` (composed WGSL), created on first use and shared after.
    ///
    /// Why: wgpu parses and validates WGSL per `create_shader_module`, and one file holds
    /// several entry points (correlation.wgsl four kernels, corners.wgsl five), each built
    /// as its own pipeline: creating the module per kernel parsed and validated the same text
    /// four or five times in every short command. A module whose creation reported an error
    /// is not kept, so each kernel built from a broken file reports it.
    pub fn shader_module(&self, label: &str, source: &str) -> Result<wgpu::ShaderModule, GpuError> {
        if let Some(m) = self
            .modules
            .lock()
            .ok()
            .and_then(|m| m.get(source).cloned())
        {
            return Ok(m);
        }
        let module = self.scoped(label, || {
            self.device
                .create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(label),
                    source: wgpu::ShaderSource::Wgsl(source.into()),
                })
        })?;
        if let Ok(mut m) = self.modules.lock() {
            m.insert(source.to_string(), module.clone());
        }
        Ok(module)
    }

    /// Runs `f` inside validation and out-of-memory error scopes and turns what they caught
    /// into an `Err` naming `what`.
    pub fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T, GpuError> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let v = pollster::block_on(validation.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = v {
            return Err(GpuError::Validation {
                what: what.to_string(),
                source: e,
            });
        }
        if o.is_some() {
            return Err(GpuError::OutOfMemory {
                what: what.to_string(),
            });
        }
        Ok(out)
    }

    fn check_binding_size(&self, what: &str, bytes: u64) -> Result<(), GpuError> {
        let limit = self
            .limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size);
        if bytes > limit {
            return Err(GpuError::TooLarge {
                what: what.to_string(),
                needed: bytes,
                limit,
            });
        }
        Ok(())
    }

    /// A storage buffer initialised from `data` (also usable as a copy source).
    pub fn storage_buffer_init<T: Pod>(
        &self,
        label: &str,
        data: &[T],
    ) -> Result<wgpu::Buffer, GpuError> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        // wgpu refuses zero-sized bindings: an empty table still gets one element of room.
        let padded;
        let contents = if bytes.is_empty() {
            padded = [0u8; 16];
            &padded[..]
        } else {
            bytes
        };
        self.check_binding_size(label, contents.len() as u64)?;
        self.scoped(label, || {
            self.device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some(label),
                    contents,
                    usage: wgpu::BufferUsages::STORAGE
                        | wgpu::BufferUsages::COPY_SRC
                        | wgpu::BufferUsages::COPY_DST,
                })
        })
    }

    /// An uninitialised storage buffer of `bytes` bytes (rounded up to 16).
    pub fn storage_buffer(&self, label: &str, bytes: u64) -> Result<wgpu::Buffer, GpuError> {
        let size = bytes.max(16).div_ceil(16) * 16;
        self.check_binding_size(label, size)?;
        self.scoped(label, || {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        })
    }

    /// A kernel's parameter block holding one `T`, bound as [`super::kernel::Binding::Params`]
    /// (a read-only storage buffer; why not a uniform buffer is said there).
    pub fn params_buffer<T: Pod>(&self, label: &str, value: &T) -> Result<wgpu::Buffer, GpuError> {
        self.scoped(label, || {
            self.device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some(label),
                    contents: bytemuck::bytes_of(value),
                    usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                })
        })
    }

    /// Submits recorded work and waits for it (with the device timeout).
    pub fn submit_and_wait(
        &self,
        what: &str,
        encoder: wgpu::CommandEncoder,
    ) -> Result<(), GpuError> {
        let t = profile::start();
        let index = self.queue.submit(Some(encoder.finish()));
        let r = self.wait(what, Some(index));
        profile::add(what, t);
        r
    }

    fn wait(&self, what: &str, index: Option<wgpu::SubmissionIndex>) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: index,
                timeout: Some(DEVICE_WAIT_TIMEOUT),
            })
            .map(|_| ())
            .map_err(|source| GpuError::Hung {
                what: what.to_string(),
                seconds: DEVICE_WAIT_TIMEOUT.as_secs_f64(),
                source,
            })
    }

    /// Copies a whole storage buffer back to the host as `T`s.
    pub fn read_buffer<T: Pod>(&self, buffer: &wgpu::Buffer) -> Result<Vec<T>, GpuError> {
        self.read_buffers(&[buffer]).map(|mut v| v.remove(0))
    }

    /// Copies several storage buffers back in one submission and one wait.
    pub fn read_buffers<T: Pod>(&self, buffers: &[&wgpu::Buffer]) -> Result<Vec<Vec<T>>, GpuError> {
        let encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
        self.submit_and_read("readback", encoder, buffers)
    }

    /// Appends copies of `buffers` to the work recorded in `encoder`, submits it all at once
    /// and reads the copies back: one submission and one wait for a kernel and its result,
    /// which matters on the per-frame paths.
    pub fn submit_and_read<T: Pod>(
        &self,
        what: &str,
        encoder: wgpu::CommandEncoder,
        buffers: &[&wgpu::Buffer],
    ) -> Result<Vec<Vec<T>>, GpuError> {
        let mut out = Vec::with_capacity(buffers.len());
        self.submit_and_visit(what, encoder, buffers, |_, v: &[T]| {
            out.push(v.to_vec());
        })?;
        Ok(out)
    }

    /// As [`GpuContext::submit_and_read`], but hands each buffer's contents to `visit`
    /// (with its index) straight from the mapped copy instead of collecting them into new
    /// vectors: a mosaic tile's readback is tens of megabytes that would be copied once more
    /// (and page-faulted in) only to be copied into the canvas.
    pub fn submit_and_visit<T: Pod>(
        &self,
        what: &str,
        mut encoder: wgpu::CommandEncoder,
        buffers: &[&wgpu::Buffer],
        mut visit: impl FnMut(usize, &[T]),
    ) -> Result<(), GpuError> {
        let mut staging = Vec::with_capacity(buffers.len());
        for b in buffers {
            let s = self.scoped(what, || {
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("readback staging"),
                    size: b.size(),
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                })
            })?;
            encoder.copy_buffer_to_buffer(b, 0, &s, 0, b.size());
            staging.push(s);
        }
        self.submit_and_wait(what, encoder)?;
        for (k, s) in staging.iter().enumerate() {
            let (tx, rx) = mpsc::channel();
            s.slice(..).map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
            self.wait(what, None)?;
            match rx.recv_timeout(DEVICE_WAIT_TIMEOUT) {
                Ok(Ok(())) => {}
                Ok(Err(source)) => {
                    return Err(GpuError::Readback {
                        what: what.to_string(),
                        source,
                    });
                }
                Err(source) => {
                    return Err(GpuError::ReadbackLost {
                        what: what.to_string(),
                        source,
                    });
                }
            }
            let view = s
                .get_mapped_range(..)
                .map_err(|source| GpuError::MapRange {
                    what: what.to_string(),
                    source,
                })?;
            let usable = view.len() / std::mem::size_of::<T>() * std::mem::size_of::<T>();
            // Mapped ranges are aligned for any T a kernel writes; copy only if one is not.
            match bytemuck::try_cast_slice::<u8, T>(&view[..usable]) {
                Ok(v) => visit(k, v),
                Err(_) => visit(k, &bytemuck::pod_collect_to_vec::<u8, T>(&view[..usable])),
            }
            drop(view);
            s.unmap();
        }
        Ok(())
    }
}

/// Opt-in wall-clock accounting of device work by label (`MOSAICNAV_PROFILE=1`): each
/// submission's submit-to-idle time (on a software adapter, the kernels' run time) and each
/// pipeline's creation, summed per label; [`profile::report`] prints the table to stderr.
pub mod profile {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    use std::time::Instant;

    /// Whether `MOSAICNAV_PROFILE` asks for the report.
    pub fn enabled() -> bool {
        static ON: OnceLock<bool> = OnceLock::new();
        *ON.get_or_init(|| std::env::var_os("MOSAICNAV_PROFILE").is_some_and(|v| v != "0"))
    }

    fn table() -> &'static Mutex<HashMap<String, (f64, u64)>> {
        static T: OnceLock<Mutex<HashMap<String, (f64, u64)>>> = OnceLock::new();
        T.get_or_init(|| Mutex::new(HashMap::new()))
    }

    /// A start time when profiling is on.
    pub fn start() -> Option<Instant> {
        enabled().then(Instant::now)
    }

    /// Adds the time since `t` to `what`'s total.
    pub fn add(what: &str, t: Option<Instant>) {
        let Some(t) = t else { return };
        let dt = t.elapsed().as_secs_f64();
        if let Ok(mut m) = table().lock() {
            let e = m.entry(what.to_string()).or_insert((0.0, 0));
            e.0 += dt;
            e.1 += 1;
        }
    }

    /// Prints the totals, largest first (nothing when profiling is off).
    pub fn report() {
        if !enabled() {
            return;
        }
        let Ok(m) = table().lock() else { return };
        let mut v: Vec<_> = m.iter().collect();
        v.sort_by(|a, b| b.1.0.total_cmp(&a.1.0));
        for (k, (s, n)) in v {
            eprintln!("profile {k:>32}: {s:8.3} s in {n} calls");
        }
    }
}
