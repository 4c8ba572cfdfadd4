//! Device setup: adapter choice by [`Backend`], the shared [`Gpu`] (device, queue, compiled
//! kernels), buffer helpers with out-of-memory capture, and readback through reusable staging
//! buffers. Nothing here panics on a missing or failing device: every failure is an
//! [`Error`] naming what went wrong, and [`Gpu::is_lost`] tells the callers to fall back.

use crate::error::{Error, Result};
use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// Which compute backend runs the compositor and post-processing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Backend {
    /// A hardware GPU adapter when one exists, else the CPU path (one line on stderr says so).
    /// Software adapters (lavapipe, llvmpipe) are not picked.
    #[default]
    Auto,
    /// The CPU path.
    Cpu,
    /// A GPU adapter, software ones included; an error when there is none.
    Gpu,
}

impl Backend {
    /// Parses `auto`, `cpu` or `gpu`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(Backend::Auto),
            "cpu" => Ok(Backend::Cpu),
            "gpu" => Ok(Backend::Gpu),
            other => Err(Error::UnknownName {
                what: "backend",
                name: other.to_string(),
                expected: "auto, cpu or gpu".into(),
            }),
        }
    }
    /// The flag value (`auto`, `cpu`, `gpu`).
    pub fn name(self) -> &'static str {
        match self {
            Backend::Auto => "auto",
            Backend::Cpu => "cpu",
            Backend::Gpu => "gpu",
        }
    }
}

impl std::str::FromStr for Backend {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Backend::parse(s)
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One adapter as `brushflow devices` lists it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterSummary {
    /// Adapter name (e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`).
    pub name: String,
    /// `DiscreteGpu`, `IntegratedGpu`, `VirtualGpu`, `Cpu` or `Other`.
    pub device_type: String,
    /// Graphics API (`Vulkan`, `Metal`, `Dx12`).
    pub backend: String,
    /// Driver name and version, as reported.
    pub driver: String,
    /// True for software adapters (device type Cpu), used only with `--backend gpu`.
    pub software: bool,
}

impl std::fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({}, {}{}{})",
            self.name,
            self.backend,
            self.device_type,
            if self.driver.is_empty() { "" } else { ", " },
            self.driver
        )?;
        if self.software {
            f.write_str(" [software: only with --backend gpu]")?;
        }
        Ok(())
    }
}

/// Drives a future to completion on this thread (wgpu's native futures resolve at once or after
/// a device poll; no async runtime is needed).
pub(crate) fn block_on<F: Future>(fut: F) -> F::Output {
    let mut fut = std::pin::pin!(fut);
    let waker = std::task::Waker::noop();
    let mut cx = std::task::Context::from_waker(waker);
    loop {
        if let std::task::Poll::Ready(v) = fut.as_mut().poll(&mut cx) {
            return v;
        }
        std::thread::yield_now();
    }
}

fn instance() -> wgpu::Instance {
    // wgpu's Vulkan loader prints a warning without XDG_RUNTIME_DIR; it is harmless.
    wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env())
}

fn summary(info: &wgpu::AdapterInfo) -> AdapterSummary {
    let driver = [info.driver.as_str(), info.driver_info.as_str()]
        .iter()
        .filter(|s| !s.is_empty())
        .copied()
        .collect::<Vec<_>>()
        .join(" ");
    AdapterSummary {
        name: info.name.clone(),
        device_type: format!("{:?}", info.device_type),
        backend: format!("{:?}", info.backend),
        driver,
        software: info.device_type == wgpu::DeviceType::Cpu,
    }
}

/// Every adapter wgpu finds (any backend compiled in), best first.
pub fn list_adapters() -> Vec<AdapterSummary> {
    let inst = instance();
    let mut v: Vec<wgpu::AdapterInfo> = block_on(inst.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(|a| a.get_info())
        .collect();
    v.sort_by_key(|i| rank(i.device_type));
    v.iter().map(summary).collect()
}

/// Preference order of device types (lower is better).
fn rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

/// The device, its queue and the compiled kernels; shared by every user in the process.
pub struct Gpu {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    info: AdapterSummary,
    lost: Arc<AtomicBool>,
    /// The last error the device reported outside an error scope.
    uncaptured: Arc<Mutex<Option<String>>>,
    pipelines: Mutex<HashMap<&'static str, Arc<wgpu::ComputePipeline>>>,
    pub(crate) limits: wgpu::Limits,
}

impl std::fmt::Debug for Gpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gpu").field("adapter", &self.info).finish()
    }
}

impl Gpu {
    /// Opens the best adapter: hardware only when `allow_software` is false (the `auto`
    /// choice), software adapters too when it is true (`--backend gpu`).
    pub fn open(allow_software: bool) -> Result<Gpu> {
        let inst = instance();
        let mut adapters = block_on(inst.enumerate_adapters(wgpu::Backends::all()));
        adapters.sort_by_key(|a| rank(a.get_info().device_type));
        let found: Vec<String> = adapters
            .iter()
            .map(|a| summary(&a.get_info()).to_string())
            .collect();
        let adapter = adapters
            .into_iter()
            .find(|a| allow_software || a.get_info().device_type != wgpu::DeviceType::Cpu)
            .ok_or_else(|| {
                Error::Gpu(if found.is_empty() {
                    "no adapter found (no Vulkan, Metal or DX12 driver; on Linux install \
                     mesa-vulkan-drivers for the software one)"
                        .to_string()
                } else {
                    format!(
                        "no hardware adapter (found only software ones: {}; use \
                         --backend gpu to run on them)",
                        found.join("; ")
                    )
                })
            })?;
        let info = summary(&adapter.get_info());
        let alimits = adapter.limits();
        // Ask for the adapter's own storage limits: frames of 4K RGB f32 exceed the 128 MiB
        // default binding size.
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: alimits.max_storage_buffer_binding_size,
            max_buffer_size: alimits.max_buffer_size,
            max_storage_buffers_per_shader_stage: alimits
                .max_storage_buffers_per_shader_stage
                .min(16),
            max_compute_workgroup_storage_size: alimits.max_compute_workgroup_storage_size,
            ..wgpu::Limits::default()
        };
        // Timestamp queries time the kernels of each in-between where the adapter has them.
        let features = adapter.features() & wgpu::Features::TIMESTAMP_QUERY;
        let (device, queue) = block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("brushflow"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| Error::Gpu(format!("{}: cannot open the device: {e}", info.name)))?;
        let lost = Arc::new(AtomicBool::new(false));
        let l2 = lost.clone();
        device.set_device_lost_callback(move |reason, msg| {
            l2.store(true, Ordering::SeqCst);
            if !matches!(reason, wgpu::DeviceLostReason::Destroyed) {
                eprintln!("brushflow: GPU device lost ({reason:?}): {msg}");
            }
        });
        let uncaptured = Arc::new(Mutex::new(None));
        let u2 = uncaptured.clone();
        // The default handler panics; keep the message and let the next call return it.
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut g) = u2.lock() {
                *g = Some(e.to_string());
            }
        }));
        Ok(Gpu {
            device,
            queue,
            info,
            lost,
            uncaptured,
            pipelines: Mutex::new(HashMap::new()),
            limits,
        })
    }

    /// The adapter in use.
    pub fn adapter(&self) -> &AdapterSummary {
        &self.info
    }

    /// True when the device has timestamp queries (the GPU time of each in-between is then
    /// measured on the device, see [`GpuTimings::gpu`](super::GpuTimings::gpu)).
    pub fn has_timestamps(&self) -> bool {
        self.device
            .features()
            .contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// True once the device was lost (a driver reset, a removed card): callers fall back.
    pub fn is_lost(&self) -> bool {
        self.lost.load(Ordering::SeqCst)
    }

    /// Returns the error the device raised outside an error scope since the last call, or an
    /// error when the device is lost.
    pub(crate) fn check(&self, what: &str) -> Result<()> {
        if self.is_lost() {
            return Err(Error::Gpu(format!(
                "device {} lost during {what}",
                self.info.name
            )));
        }
        if let Some(msg) = self.uncaptured.lock().ok().and_then(|mut g| g.take()) {
            return Err(Error::Gpu(format!("{what}: {msg}")));
        }
        Ok(())
    }

    /// Waits until the queue is idle.
    pub(crate) fn wait(&self, what: &str) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Gpu(format!("{what}: {e}")))?;
        self.check(what)
    }

    /// Waits for a `map_async` callback that stores its result in `done`. The callback runs
    /// on whichever thread polls the device: when another thread's poll took our submission,
    /// our own poll returns at once while that thread may still be running the callback, so
    /// this keeps polling (a few seconds at most) until the result is there.
    pub(crate) fn wait_mapped<T>(&self, what: &str, done: &Mutex<Option<T>>) -> Result<Option<T>> {
        let start = std::time::Instant::now();
        loop {
            self.wait(what)?;
            if let Some(r) = done.lock().ok().and_then(|mut g| g.take()) {
                return Ok(Some(r));
            }
            if start.elapsed() > std::time::Duration::from_secs(10) {
                return Ok(None);
            }
            std::thread::yield_now();
        }
    }

    /// A storage buffer of `bytes` bytes (at least 4), usable as a copy source and target; an
    /// out-of-memory or over-limit size is an error.
    pub(crate) fn storage(&self, label: &str, bytes: u64) -> Result<wgpu::Buffer> {
        let bytes = bytes.max(4).next_multiple_of(4);
        if bytes > self.limits.max_storage_buffer_binding_size as u64 {
            return Err(Error::Gpu(format!(
                "buffer `{label}` needs {bytes} bytes, over the adapter's limit of {} \
                 (frame too large for this device)",
                self.limits.max_storage_buffer_binding_size
            )));
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let b = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        if let Some(e) = block_on(scope.pop()) {
            return Err(Error::Gpu(format!(
                "out of memory allocating `{label}` ({bytes} bytes): {e}"
            )));
        }
        Ok(b)
    }

    /// A storage buffer holding `data`.
    pub(crate) fn upload<T: bytemuck::Pod>(&self, label: &str, data: &[T]) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let b = self.storage(label, bytes.len() as u64)?;
        self.write(&b, 0, data);
        Ok(b)
    }

    /// Writes `data` into `buf` at byte `offset` (queued; lands before the next submission).
    pub(crate) fn write<T: bytemuck::Pod>(&self, buf: &wgpu::Buffer, offset: u64, data: &[T]) {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if bytes.is_empty() {
            return;
        }
        if bytes.len() % 4 == 0 {
            self.queue.write_buffer(buf, offset, bytes);
        } else {
            let mut v = bytes.to_vec();
            v.resize(bytes.len().next_multiple_of(4), 0);
            self.queue.write_buffer(buf, offset, &v);
        }
    }

    /// A small uniform buffer of 32-bit words (padded to 16 bytes).
    pub(crate) fn uniform(&self, words: &[u32]) -> wgpu::Buffer {
        let mut v = words.to_vec();
        v.resize(words.len().next_multiple_of(4).max(4), 0);
        let b = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("params"),
            size: (v.len() * 4) as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.queue.write_buffer(&b, 0, bytemuck::cast_slice(&v));
        b
    }

    /// The compute pipeline of WGSL entry point `entry` in `source` (the shared helpers of
    /// `common.wgsl` prepended), compiled once per process and name.
    pub(crate) fn pipeline(
        &self,
        name: &'static str,
        source: &str,
        entry: &str,
    ) -> Result<Arc<wgpu::ComputePipeline>> {
        let mut map = self
            .pipelines
            .lock()
            .map_err(|_| Error::Gpu("pipeline cache poisoned".into()))?;
        if let Some(p) = map.get(name) {
            return Ok(p.clone());
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let code = format!("{}\n{}", super::shaders::COMMON, source);
        let module = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(code.into()),
            });
        let pipe = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: None,
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            });
        if let Some(e) = block_on(scope.pop()) {
            return Err(Error::Gpu(format!("kernel `{name}` failed to build: {e}")));
        }
        let p = Arc::new(pipe);
        map.insert(name, p.clone());
        Ok(p)
    }

    /// Records one dispatch of `pipe` over `groups` workgroups with `buffers` bound to
    /// bindings 0, 1, ... of group 0.
    pub(crate) fn dispatch(
        &self,
        enc: &mut wgpu::CommandEncoder,
        pipe: &wgpu::ComputePipeline,
        buffers: &[&wgpu::Buffer],
        groups: (u32, u32, u32),
    ) {
        let at: Vec<(u32, &wgpu::Buffer)> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| (i as u32, *b))
            .collect();
        self.dispatch_at(enc, pipe, &at, groups)
    }

    /// [`Gpu::dispatch`] with explicit binding numbers (for entry points that use only some of
    /// a shader's bindings).
    pub(crate) fn dispatch_at(
        &self,
        enc: &mut wgpu::CommandEncoder,
        pipe: &wgpu::ComputePipeline,
        buffers: &[(u32, &wgpu::Buffer)],
        groups: (u32, u32, u32),
    ) {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: *i,
                resource: b.as_entire_binding(),
            })
            .collect();
        let bg = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipe.get_bind_group_layout(0),
            entries: &entries,
        });
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
        pass.set_pipeline(pipe);
        pass.set_bind_group(0, &bg, &[]);
        pass.dispatch_workgroups(groups.0.max(1), groups.1.max(1), groups.2.max(1));
    }

    /// A new command encoder.
    pub(crate) fn encoder(&self) -> wgpu::CommandEncoder {
        self.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default())
    }
}

/// A reusable pair of MAP_READ staging buffers: downloads alternate between them, so the copy
/// of the next frame can be recorded while the previous one is still being read back.
pub(crate) struct Staging {
    bufs: [Option<(wgpu::Buffer, u64)>; 2],
    next: usize,
}

impl Staging {
    pub(crate) fn new() -> Self {
        Staging {
            bufs: [None, None],
            next: 0,
        }
    }

    /// Copies `bytes` bytes of `src` into the next staging buffer (grown when needed) within
    /// `enc`; returns the slot to read with [`Staging::read`] after submitting `enc`.
    pub(crate) fn copy_from(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        src: &wgpu::Buffer,
        bytes: u64,
    ) -> usize {
        let slot = self.next;
        self.next = 1 - self.next;
        let bytes = bytes.max(4).next_multiple_of(4);
        let fits = matches!(&self.bufs[slot], Some((_, cap)) if *cap >= bytes);
        if !fits {
            let b = gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("staging"),
                size: bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            self.bufs[slot] = Some((b, bytes));
        }
        let (b, _) = self.bufs[slot].as_ref().expect("just set");
        enc.copy_buffer_to_buffer(src, 0, b, 0, bytes);
        slot
    }

    /// Maps staging `slot` (its copy submitted), waits, and copies `out.len()` elements out.
    pub(crate) fn read<T: bytemuck::Pod>(
        &mut self,
        gpu: &Gpu,
        slot: usize,
        out: &mut [T],
    ) -> Result<()> {
        let (b, _) = self.bufs[slot]
            .as_ref()
            .ok_or_else(|| Error::Gpu("staging buffer read before any copy".into()))?;
        let bytes = (std::mem::size_of_val(out) as u64)
            .max(4)
            .next_multiple_of(4);
        let slice = b.slice(0..bytes);
        let done: Arc<Mutex<Option<std::result::Result<(), wgpu::BufferAsyncError>>>> =
            Arc::new(Mutex::new(None));
        let d2 = done.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            if let Ok(mut g) = d2.lock() {
                *g = Some(r);
            }
        });
        let r = gpu.wait_mapped("readback", &done)?;
        match r {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(Error::Gpu(format!("readback failed: {e}"))),
            None => return Err(Error::Gpu("readback did not complete".into())),
        }
        {
            let view = slice
                .get_mapped_range()
                .map_err(|e| Error::Gpu(format!("readback map: {e}")))?;
            let n = std::mem::size_of_val(out);
            bytemuck::cast_slice_mut::<T, u8>(out).copy_from_slice(&view[..n]);
        }
        b.unmap();
        Ok(())
    }
}

/// Two timestamp queries around the kernels of one in-between: an empty compute pass writes
/// the first before them and another the second after them (only `TIMESTAMP_QUERY` is needed,
/// not timestamps inside encoders), resolved and read back with the frame.
pub(crate) struct Timer {
    set: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    read: wgpu::Buffer,
    period_ns: f64,
}

impl Timer {
    /// None where the device has no timestamp queries.
    pub(crate) fn new(gpu: &Gpu) -> Option<Timer> {
        if !gpu.has_timestamps() {
            return None;
        }
        let set = gpu.device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("in-between timestamps"),
            ty: wgpu::QueryType::Timestamp,
            count: 2,
        });
        let resolve = gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("timestamps resolve"),
            size: 16,
            usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let read = gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("timestamps read"),
            size: 16,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Some(Timer {
            set,
            resolve,
            read,
            period_ns: gpu.queue.get_timestamp_period() as f64,
        })
    }

    fn pass(&self, enc: &mut wgpu::CommandEncoder, begin: Option<u32>, end: Option<u32>) {
        let _ = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("timestamp"),
            timestamp_writes: Some(wgpu::ComputePassTimestampWrites {
                query_set: &self.set,
                beginning_of_pass_write_index: begin,
                end_of_pass_write_index: end,
            }),
        });
    }

    /// Records the first timestamp (before the in-between's kernels).
    pub(crate) fn begin(&self, enc: &mut wgpu::CommandEncoder) {
        self.pass(enc, Some(0), None);
    }

    /// Records the second timestamp and the copy of both into the readback buffer.
    pub(crate) fn end(&self, enc: &mut wgpu::CommandEncoder) {
        self.pass(enc, None, Some(1));
        enc.resolve_query_set(&self.set, 0..2, &self.resolve, 0);
        enc.copy_buffer_to_buffer(&self.resolve, 0, &self.read, 0, 16);
    }

    /// The time between the two timestamps of the last submitted in-between (None when the
    /// counter went backwards, as some drivers report across power states).
    pub(crate) fn read(&self, gpu: &Gpu) -> Result<Option<std::time::Duration>> {
        let slice = self.read.slice(..);
        let done = Arc::new(Mutex::new(None));
        let d2 = done.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            if let Ok(mut g) = d2.lock() {
                *g = Some(r);
            }
        });
        match gpu.wait_mapped("timestamp readback", &done)? {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(Error::Gpu(format!("timestamp readback failed: {e}"))),
            None => return Err(Error::Gpu("timestamp readback did not complete".into())),
        }
        let (a, b) = {
            let view = slice
                .get_mapped_range()
                .map_err(|e| Error::Gpu(format!("timestamp map: {e}")))?;
            let word = |k: usize| u64::from_le_bytes(view[k..k + 8].try_into().expect("8 bytes"));
            (word(0), word(8))
        };
        self.read.unmap();
        Ok((b >= a).then(|| {
            std::time::Duration::from_nanos(((b - a) as f64 * self.period_ns).round() as u64)
        }))
    }
}

/// Timings of the in-betweens made since the last [`take_device_times`] (at most
/// `MAX_TIMES`, the oldest dropped), for `brushflow bench`.
static DEVICE_TIMES: Mutex<Vec<super::GpuTimings>> = Mutex::new(Vec::new());
const MAX_TIMES: usize = 1 << 16;

pub(crate) fn record_device_time(t: super::GpuTimings) {
    if let Ok(mut v) = DEVICE_TIMES.lock() {
        if v.len() >= MAX_TIMES {
            v.remove(0);
        }
        v.push(t);
    }
}

/// The timings of every GPU in-between of this process since the last call (and clears
/// them): `brushflow bench` reports them as the `gpu` row.
pub fn take_device_times() -> Vec<super::GpuTimings> {
    DEVICE_TIMES
        .lock()
        .map(|mut v| std::mem::take(&mut *v))
        .unwrap_or_default()
}

/// Downloads `out.len()` elements of `src` with a one-off staging buffer (tests, rare reads).
pub(crate) fn download<T: bytemuck::Pod>(
    gpu: &Gpu,
    src: &wgpu::Buffer,
    out: &mut [T],
) -> Result<()> {
    let mut st = Staging::new();
    let mut enc = gpu.encoder();
    let slot = st.copy_from(gpu, &mut enc, src, std::mem::size_of_val(out) as u64);
    gpu.queue.submit([enc.finish()]);
    st.read(gpu, slot, out)
}

/// The text of an error without the `GPU: ` of [`Error::Gpu`].
fn message(e: Error) -> String {
    match e {
        Error::Gpu(m) => m,
        other => other.to_string(),
    }
}

static SHARED_HW: OnceLock<std::result::Result<Arc<Gpu>, String>> = OnceLock::new();
static SHARED_ANY: OnceLock<std::result::Result<Arc<Gpu>, String>> = OnceLock::new();
static AUTO_NOTE: std::sync::Once = std::sync::Once::new();
/// The process-wide device for `backend`, opened on first use: `Cpu` gives `Ok(None)`; `Auto`
/// gives the hardware device or `Ok(None)` after one line on stderr saying the CPU path runs
/// (unless `quiet`); `Gpu` gives a device (software allowed) or the error saying why there is
/// none.
pub fn shared(backend: Backend, quiet: bool) -> Result<Option<Arc<Gpu>>> {
    match backend {
        Backend::Cpu => Ok(None),
        Backend::Auto => {
            let r = SHARED_HW.get_or_init(|| Gpu::open(false).map(Arc::new).map_err(message));
            match r {
                Ok(g) if !g.is_lost() => Ok(Some(g.clone())),
                Ok(g) => {
                    AUTO_NOTE.call_once(|| {
                        eprintln!(
                            "brushflow: GPU {} was lost; using the CPU path",
                            g.adapter().name
                        )
                    });
                    Ok(None)
                }
                Err(msg) => {
                    AUTO_NOTE.call_once(|| {
                        if !quiet {
                            eprintln!("brushflow: backend auto: {msg}; using the CPU path");
                        }
                    });
                    Ok(None)
                }
            }
        }
        Backend::Gpu => {
            let r = SHARED_ANY.get_or_init(|| Gpu::open(true).map(Arc::new).map_err(message));
            match r {
                Ok(g) if !g.is_lost() => Ok(Some(g.clone())),
                Ok(g) => Err(Error::Gpu(format!(
                    "device {} was lost (--backend gpu)",
                    g.adapter().name
                ))),
                Err(msg) => Err(Error::Gpu(format!("{msg} (--backend gpu)"))),
            }
        }
    }
}
