//! The runtime: buffer pool, staging arena, kernel cache, one command buffer per flush with
//! hazard-tracked barriers, timestamps, fenced submission.
//!
//! Everything is recorded into one primary command buffer until [`Gpu::flush`] (or a
//! download, which flushes): a whole graph is one submission. Barriers are placed only where
//! a command touches a buffer that an earlier, not yet synchronised command wrote (read after
//! write, write after write) or read (write after read).

use crate::device::{Context, DeviceInfo, Options, Storage};
use crate::error::{Error, Result};
use crate::shader::{BindingKind, ShaderInfo, compile_wgsl};
use ash::vk;
use std::collections::{HashMap, HashSet};
use std::format;
use std::string::String;
use std::sync::{Arc, Mutex, MutexGuard};
use std::vec::Vec;

/// Smallest buffer the pool hands out, in bytes.
const MIN_BUFFER: u64 = 256;
/// Sets per descriptor pool (one chain of pools per kernel).
const SETS_PER_POOL: u32 = 64;
/// Timestamp queries per flush (one per command plus one at the start).
const MAX_QUERIES: u32 = 4096;
/// Smallest staging chunk, in bytes.
const STAGING_CHUNK: u64 = 4 << 20;

/// A WGSL compute kernel: a unique name (the cache key) and its own source, which
/// [`kernels::compose`](crate::kernels::compose) completes with the shared parts (the
/// activations and workgroup index, and the one-thread-per-item entry point for a kernel that
/// defines `fn each(i)` instead of its own `@compute` entry).
#[derive(Debug, Clone, Copy)]
pub struct Kernel {
    /// Unique name; also the label of its timings.
    pub name: &'static str,
    /// The kernel's own WGSL.
    pub source: &'static str,
}

/// The GPU time of one recorded command of the last flush.
#[derive(Debug, Clone, PartialEq)]
pub struct OpTiming {
    /// The kernel name, or `upload` / `download` / `fill`.
    pub name: &'static str,
    /// Nanoseconds between the end of the previous command and the end of this one
    /// (`timestampPeriod` applied). Commands that need no barrier between them overlap.
    pub gpu_ns: f64,
}

/// Rounds a request up to the pool's size class: 256 B, then `2^k` and `3 * 2^(k-1)`.
fn size_class(bytes: u64) -> u64 {
    let b = bytes.max(MIN_BUFFER);
    let p = b.next_power_of_two();
    let three_quarters = p / 4 * 3;
    if b <= three_quarters && three_quarters >= MIN_BUFFER {
        three_quarters
    } else {
        p
    }
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct RawBuffer {
    pub buffer: vk::Buffer,
    pub memory: vk::DeviceMemory,
    pub size: u64,
}

struct StagingChunk {
    raw: RawBuffer,
    ptr: *mut u8,
    used: u64,
}

struct Pipeline {
    info: ShaderInfo,
    set_layout: vk::DescriptorSetLayout,
    layout: vk::PipelineLayout,
    pipeline: vk::Pipeline,
    pools: Vec<vk::DescriptorPool>,
    /// The pool sets are taken from now.
    cur: usize,
    /// Sets taken from `pools[cur]`.
    used: u32,
}

/// A pending copy from a staging chunk into host memory, done after the fence.
struct Readback {
    chunk: usize,
    offset: u64,
    len: usize,
    slot: usize,
}

#[derive(Default)]
struct Hazards {
    written: HashSet<vk::Buffer>,
    read: HashSet<vk::Buffer>,
    src_stages: vk::PipelineStageFlags,
    src_access: vk::AccessFlags,
}

struct State {
    pool: HashMap<u64, Vec<RawBuffer>>,
    live_bytes: u64,
    staging: Vec<StagingChunk>,
    /// By kernel name and the bit set of its bindings stored as f16.
    pipelines: HashMap<(&'static str, u32), Pipeline>,
    command_pool: vk::CommandPool,
    cmd: vk::CommandBuffer,
    fence: vk::Fence,
    recording: bool,
    hazards: Hazards,
    query_pool: Option<vk::QueryPool>,
    labels: Vec<&'static str>,
    timings: Vec<OpTiming>,
    readbacks: Vec<Readback>,
    results: Vec<Vec<u8>>,
    lost: Option<Error>,
}

// SAFETY: the raw mapped pointers in `StagingChunk` are only touched while the `Mutex`
// around `State` is held.
unsafe impl Send for State {}

pub(crate) struct Shared {
    ctx: Context,
    state: Mutex<State>,
}

/// An open Vulkan device with its queue, pools and caches. Cheap to clone (shared handle).
#[derive(Clone)]
pub struct Gpu {
    shared: Arc<Shared>,
}

/// A device buffer from the pool; goes back to the pool when dropped (it may be reused by a
/// later command of the same recording: the hazard tracker orders the reuse).
pub struct Buffer {
    raw: RawBuffer,
    len: u64,
    storage: Storage,
    shared: Arc<Shared>,
}

impl std::fmt::Debug for Buffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Buffer")
            .field("len", &self.len)
            .field("storage", &self.storage)
            .finish_non_exhaustive()
    }
}

impl Buffer {
    /// Size in bytes that was asked for (the allocation may be larger).
    pub fn len(&self) -> u64 {
        self.len
    }

    /// `true` for a zero-byte request.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// How the kernels see its real-valued elements (`f32` unless made by
    /// [`Gpu::alloc_reals`] with [`Storage::F16`]).
    pub fn storage(&self) -> Storage {
        self.storage
    }
}

impl Drop for Buffer {
    fn drop(&mut self) {
        if let Ok(mut st) = self.shared.state.lock() {
            st.live_bytes -= self.raw.size;
            st.pool.entry(self.raw.size).or_default().push(self.raw);
        }
    }
}

impl std::fmt::Debug for Gpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gpu")
            .field("device", &self.shared.ctx.info)
            .finish()
    }
}

fn vkr<T>(call: &'static str, r: core::result::Result<T, vk::Result>) -> Result<T> {
    r.map_err(|e| Error::vk(call, e))
}

impl Gpu {
    /// Opens the device chosen by `options`. Errors for which [`Error::is_unavailable`] holds
    /// mean "use the CPU backend".
    pub fn new(options: Options) -> Result<Self> {
        let ctx = Context::new(options)?;
        let d = &ctx.device;
        let pool_ci = vk::CommandPoolCreateInfo::default()
            .queue_family_index(ctx.queue_family)
            .flags(vk::CommandPoolCreateFlags::TRANSIENT);
        // SAFETY: valid device and create infos; the objects are destroyed in `Drop`.
        let made = unsafe {
            d.create_command_pool(&pool_ci, None)
                .and_then(|command_pool| {
                    let ai = vk::CommandBufferAllocateInfo::default()
                        .command_pool(command_pool)
                        .level(vk::CommandBufferLevel::PRIMARY)
                        .command_buffer_count(1);
                    let cmd = d.allocate_command_buffers(&ai)?[0];
                    let fence = d.create_fence(&vk::FenceCreateInfo::default(), None)?;
                    let query_pool = if ctx.options.timestamps && ctx.timestamp_mask != 0 {
                        let qi = vk::QueryPoolCreateInfo::default()
                            .query_type(vk::QueryType::TIMESTAMP)
                            .query_count(MAX_QUERIES);
                        Some(d.create_query_pool(&qi, None)?)
                    } else {
                        None
                    };
                    Ok((command_pool, cmd, fence, query_pool))
                })
        };
        let (command_pool, cmd, fence, query_pool) = vkr("creating the command pool", made)?;
        let state = State {
            pool: HashMap::new(),
            live_bytes: 0,
            staging: Vec::new(),
            pipelines: HashMap::new(),
            command_pool,
            cmd,
            fence,
            recording: false,
            hazards: Hazards::default(),
            query_pool,
            labels: Vec::new(),
            timings: Vec::new(),
            readbacks: Vec::new(),
            results: Vec::new(),
            lost: None,
        };
        Ok(Gpu {
            shared: Arc::new(Shared {
                ctx,
                state: Mutex::new(state),
            }),
        })
    }

    /// Opens the device with [`Options::from_env`].
    pub fn from_env() -> Result<Self> {
        Gpu::new(Options::from_env())
    }

    /// The selected device.
    pub fn info(&self) -> &DeviceInfo {
        &self.shared.ctx.info
    }

    /// The options the backend was opened with.
    pub fn options(&self) -> &Options {
        &self.shared.ctx.options
    }

    /// `maxComputeWorkGroupCount[0]`.
    pub(crate) fn max_groups_x(&self) -> u32 {
        self.shared.ctx.limits.max_compute_work_group_count[0]
    }

    /// Validation-layer messages so far (empty unless [`Options::validation`]).
    pub fn validation_messages(&self) -> Vec<String> {
        self.shared
            .ctx
            .messages
            .lock()
            .map(|v| v.clone())
            .unwrap_or_default()
    }

    /// Bytes held by live buffers, and bytes idle in the pool.
    pub fn memory_in_use(&self) -> (u64, u64) {
        let st = self.lock().ok();
        st.map(|st| {
            (
                st.live_bytes,
                st.pool.iter().map(|(s, v)| s * v.len() as u64).sum(),
            )
        })
        .unwrap_or((0, 0))
    }

    /// Per-command GPU times of the last flush, in recording order (empty when timestamps
    /// are off or unsupported).
    pub fn last_timings(&self) -> Vec<OpTiming> {
        self.lock().map(|st| st.timings.clone()).unwrap_or_default()
    }

    fn lock(&self) -> Result<MutexGuard<'_, State>> {
        let st = self.shared.state.lock().map_err(|_| Error::DeviceLost)?;
        match &st.lost {
            Some(e) => Err(e.clone()),
            None => Ok(st),
        }
    }

    /// A buffer of at least `bytes` bytes (contents undefined) from the pool; kernels see
    /// its real-valued elements as `f32`.
    pub fn alloc(&self, bytes: u64) -> Result<Buffer> {
        self.alloc_as(bytes, Storage::F32)
    }

    /// A buffer for `count` real numbers stored as `storage` (the bytes rounded up to whole
    /// 32-bit words). [`Storage::F16`] needs a device opened with it
    /// ([`Options::storage`]), else [`Error::Unsupported`].
    pub fn alloc_reals(&self, count: u64, storage: Storage) -> Result<Buffer> {
        if storage == Storage::F16 && self.shared.ctx.options.storage != Storage::F16 {
            return Err(Error::Unsupported(
                "an f16 buffer on a device opened without f16 storage (Options::storage)".into(),
            ));
        }
        let bytes = (count * storage.bytes() as u64).div_ceil(4) * 4;
        self.alloc_as(bytes, storage)
    }

    fn alloc_as(&self, bytes: u64, storage: Storage) -> Result<Buffer> {
        let mut st = self.lock()?;
        let size = size_class(bytes);
        let raw = match st.pool.get_mut(&size).and_then(|v| v.pop()) {
            Some(r) => r,
            None => self.shared.create_buffer(
                size,
                vk::BufferUsageFlags::STORAGE_BUFFER
                    | vk::BufferUsageFlags::TRANSFER_SRC
                    | vk::BufferUsageFlags::TRANSFER_DST,
                &[
                    vk::MemoryPropertyFlags::DEVICE_LOCAL,
                    vk::MemoryPropertyFlags::empty(),
                ],
            )?,
        };
        st.live_bytes += raw.size;
        Ok(Buffer {
            raw,
            len: bytes,
            storage,
            shared: self.shared.clone(),
        })
    }

    /// Records a copy of `data` into `dst` at byte `offset` (through the staging arena).
    pub fn upload(&self, dst: &Buffer, offset: u64, data: &[u8]) -> Result<()> {
        if offset + data.len() as u64 > dst.raw.size {
            return Err(Error::Shape(format!(
                "upload of {} bytes at {offset} into a {}-byte buffer",
                data.len(),
                dst.raw.size
            )));
        }
        if data.is_empty() {
            return Ok(());
        }
        let mut st = self.lock()?;
        let (chunk, soff) = self.shared.staging(&mut st, data.len() as u64)?;
        // SAFETY: the chunk is mapped, `soff..soff + len` is inside it and not in use by any
        // pending command (the arena is reset only after the fence).
        unsafe {
            core::ptr::copy_nonoverlapping(
                data.as_ptr(),
                st.staging[chunk].ptr.add(soff as usize),
                data.len(),
            );
        }
        let src = st.staging[chunk].raw.buffer;
        self.shared
            .begin_transfer(&mut st, &[], &[dst.raw.buffer])?;
        let region = vk::BufferCopy {
            src_offset: soff,
            dst_offset: offset,
            size: data.len() as u64,
        };
        // SAFETY: recording state; both buffers live; region in range (checked above).
        unsafe {
            self.shared
                .ctx
                .device
                .cmd_copy_buffer(st.cmd, src, dst.raw.buffer, &[region])
        };
        self.shared.timestamp(&mut st, "upload");
        Ok(())
    }

    /// Records a fill of `dst`'s first `bytes` (rounded up to 4) with the 32-bit `word`.
    pub fn fill(&self, dst: &Buffer, bytes: u64, word: u32) -> Result<()> {
        let mut st = self.lock()?;
        self.shared
            .begin_transfer(&mut st, &[], &[dst.raw.buffer])?;
        let size = bytes.div_ceil(4) * 4;
        // SAFETY: recording state; size within the allocation (multiple of 4, <= size class).
        unsafe {
            self.shared.ctx.device.cmd_fill_buffer(
                st.cmd,
                dst.raw.buffer,
                0,
                size.min(dst.raw.size),
                word,
            )
        };
        self.shared.timestamp(&mut st, "fill");
        Ok(())
    }

    /// Flushes everything recorded so far plus a copy of `src`'s first `bytes`, and returns
    /// those bytes.
    pub fn download(&self, src: &Buffer, bytes: u64) -> Result<Vec<u8>> {
        let mut out = self.download_many(&[(src, bytes)])?;
        Ok(out.pop().unwrap_or_default())
    }

    /// [`Gpu::download`] of several buffers in one submission.
    pub fn download_many(&self, srcs: &[(&Buffer, u64)]) -> Result<Vec<Vec<u8>>> {
        {
            let mut st = self.lock()?;
            for (i, (src, bytes)) in srcs.iter().enumerate() {
                if *bytes > src.raw.size {
                    return Err(Error::Shape(format!(
                        "download of {bytes} bytes from a {}-byte buffer",
                        src.raw.size
                    )));
                }
                if *bytes == 0 {
                    st.readbacks.push(Readback {
                        chunk: 0,
                        offset: 0,
                        len: 0,
                        slot: i,
                    });
                    continue;
                }
                let (chunk, soff) = self.shared.staging(&mut st, *bytes)?;
                let dst = st.staging[chunk].raw.buffer;
                self.shared
                    .begin_transfer(&mut st, &[src.raw.buffer], &[dst])?;
                let region = vk::BufferCopy {
                    src_offset: 0,
                    dst_offset: soff,
                    size: *bytes,
                };
                // SAFETY: recording state; both buffers live; region in range.
                unsafe {
                    self.shared
                        .ctx
                        .device
                        .cmd_copy_buffer(st.cmd, src.raw.buffer, dst, &[region])
                };
                self.shared.timestamp(&mut st, "download");
                st.readbacks.push(Readback {
                    chunk,
                    offset: soff,
                    len: *bytes as usize,
                    slot: i,
                });
            }
        }
        self.flush()?;
        let mut st = self.lock()?;
        let mut res = core::mem::take(&mut st.results);
        res.resize(srcs.len(), Vec::new());
        Ok(res)
    }

    /// Records one dispatch of `kernel` with `buffers` bound in binding order, the immediate
    /// block `push` (its size must match the kernel's) and `groups` workgroups.
    ///
    /// # Safety
    /// The kernel, run with these buffers, immediates and workgroup counts, must access only
    /// elements inside each bound buffer's allocation and must finish (see the safety
    /// contract in the crate README). Counts, sizes and binding kinds are checked here.
    pub unsafe fn dispatch(
        &self,
        kernel: Kernel,
        buffers: &[&Buffer],
        push: &[u32],
        groups: [u32; 3],
    ) -> Result<()> {
        let half = buffers
            .iter()
            .enumerate()
            .filter(|(_, b)| b.storage == Storage::F16)
            .fold(0u32, |m, (i, _)| {
                m | 1u32.checked_shl(i as u32).unwrap_or(0)
            });
        let mut st = self.lock()?;
        self.shared.pipeline(&mut st, kernel, half)?;
        let (set_layout, pipe, layout, kinds, push_size) = {
            let p = &st.pipelines[&(kernel.name, half)];
            (
                p.set_layout,
                p.pipeline,
                p.layout,
                p.info.bindings.clone(),
                p.info.push_size,
            )
        };
        if kinds.len() != buffers.len() || push_size as usize != push.len() * 4 {
            return Err(Error::Shape(format!(
                "{}: {} buffers / {} push bytes given, kernel wants {} / {}",
                kernel.name,
                buffers.len(),
                push.len() * 4,
                kinds.len(),
                push_size
            )));
        }
        let lim = self.shared.ctx.limits.max_compute_work_group_count;
        if groups.iter().zip(lim).any(|(g, l)| *g > l) {
            return Err(Error::Shape(format!(
                "{}: {groups:?} workgroups exceed {lim:?}",
                kernel.name
            )));
        }
        if groups.contains(&0) {
            return Ok(());
        }
        let set = self
            .shared
            .descriptor_set(&mut st, (kernel.name, half), set_layout)?;
        let infos: Vec<[vk::DescriptorBufferInfo; 1]> = buffers
            .iter()
            .map(|b| {
                [vk::DescriptorBufferInfo {
                    buffer: b.raw.buffer,
                    offset: 0,
                    range: vk::WHOLE_SIZE,
                }]
            })
            .collect();
        let writes: Vec<vk::WriteDescriptorSet<'_>> = infos
            .iter()
            .enumerate()
            .map(|(i, info)| {
                let ty = match kinds[i] {
                    BindingKind::Uniform => vk::DescriptorType::UNIFORM_BUFFER,
                    _ => vk::DescriptorType::STORAGE_BUFFER,
                };
                vk::WriteDescriptorSet::default()
                    .dst_set(set)
                    .dst_binding(i as u32)
                    .descriptor_type(ty)
                    .buffer_info(info)
            })
            .collect();
        let reads: Vec<vk::Buffer> = buffers.iter().map(|b| b.raw.buffer).collect();
        let written: Vec<vk::Buffer> = buffers
            .iter()
            .zip(&kinds)
            .filter(|(_, k)| k.writes())
            .map(|(b, _)| b.raw.buffer)
            .collect();
        self.shared.begin(&mut st)?;
        self.shared.hazard(
            &mut st,
            &reads,
            &written,
            vk::PipelineStageFlags::COMPUTE_SHADER,
        );
        let d = &self.shared.ctx.device;
        // SAFETY: the set is fresh (not used by any pending command), the buffers are live,
        // the pipeline and layout match the set layout, the push range matches the layout.
        unsafe {
            d.update_descriptor_sets(&writes, &[]);
            d.cmd_bind_pipeline(st.cmd, vk::PipelineBindPoint::COMPUTE, pipe);
            d.cmd_bind_descriptor_sets(
                st.cmd,
                vk::PipelineBindPoint::COMPUTE,
                layout,
                0,
                &[set],
                &[],
            );
            if push_size > 0 {
                let bytes: Vec<u8> = push.iter().flat_map(|w| w.to_ne_bytes()).collect();
                d.cmd_push_constants(st.cmd, layout, vk::ShaderStageFlags::COMPUTE, 0, &bytes);
            }
            d.cmd_dispatch(st.cmd, groups[0], groups[1], groups[2]);
        }
        self.shared.timestamp(&mut st, kernel.name);
        Ok(())
    }

    /// Submits everything recorded since the last flush and waits for it (with the fence
    /// timeout). A no-op when nothing was recorded. Any failure here disables the backend:
    /// later calls return [`Error::DeviceLost`] (or the [`Error::Timeout`] that happened).
    pub fn flush(&self) -> Result<()> {
        let mut st = self.lock()?;
        match self.shared.submit(&mut st) {
            Ok(()) => Ok(()),
            Err(e) => {
                // The command buffer is in an unknown state (pending, or executable without a
                // reset flag): nothing more can be recorded safely.
                st.lost = Some(match e {
                    Error::DeviceLost | Error::Timeout(_) => e.clone(),
                    _ => Error::DeviceLost,
                });
                Err(e)
            }
        }
    }

    /// Compiles (once) and creates the pipeline of `kernel` with every binding stored as
    /// `f32` now, so that the first use does not pay for it.
    pub fn prepare(&self, kernel: Kernel) -> Result<()> {
        let mut st = self.lock()?;
        self.shared.pipeline(&mut st, kernel, 0)
    }
}

impl Shared {
    fn create_buffer(
        &self,
        size: u64,
        usage: vk::BufferUsageFlags,
        want: &[vk::MemoryPropertyFlags],
    ) -> Result<RawBuffer> {
        let d = &self.ctx.device;
        let ci = vk::BufferCreateInfo::default()
            .size(size)
            .usage(usage)
            .sharing_mode(vk::SharingMode::EXCLUSIVE);
        // SAFETY: valid create info; on any failure what was created is destroyed.
        unsafe {
            let buffer = vkr("vkCreateBuffer", d.create_buffer(&ci, None))?;
            let req = d.get_buffer_memory_requirements(buffer);
            let ty = match self.ctx.memory_type(req.memory_type_bits, want) {
                Ok(t) => t,
                Err(e) => {
                    d.destroy_buffer(buffer, None);
                    return Err(e);
                }
            };
            let ai = vk::MemoryAllocateInfo::default()
                .allocation_size(req.size)
                .memory_type_index(ty);
            let memory = match d.allocate_memory(&ai, None) {
                Ok(m) => m,
                Err(r) => {
                    d.destroy_buffer(buffer, None);
                    return Err(Error::vk("vkAllocateMemory", r));
                }
            };
            if let Err(r) = d.bind_buffer_memory(buffer, memory, 0) {
                d.destroy_buffer(buffer, None);
                d.free_memory(memory, None);
                return Err(Error::vk("vkBindBufferMemory", r));
            }
            Ok(RawBuffer {
                buffer,
                memory,
                size,
            })
        }
    }

    fn destroy_buffer(&self, raw: RawBuffer) {
        // SAFETY: the buffer is idle (callers wait for the queue first).
        unsafe {
            self.ctx.device.destroy_buffer(raw.buffer, None);
            self.ctx.device.free_memory(raw.memory, None);
        }
    }

    /// `bytes` of host-visible staging memory valid until the next flush completes:
    /// (chunk index, offset). Offsets are 16-byte aligned.
    fn staging(&self, st: &mut State, bytes: u64) -> Result<(usize, u64)> {
        for (i, c) in st.staging.iter_mut().enumerate() {
            let off = c.used.div_ceil(16) * 16;
            if off + bytes <= c.raw.size {
                c.used = off + bytes;
                return Ok((i, off));
            }
        }
        let size = size_class(bytes.max(STAGING_CHUNK));
        let raw = self.create_buffer(
            size,
            vk::BufferUsageFlags::TRANSFER_SRC | vk::BufferUsageFlags::TRANSFER_DST,
            &[
                vk::MemoryPropertyFlags::HOST_VISIBLE
                    | vk::MemoryPropertyFlags::HOST_COHERENT
                    | vk::MemoryPropertyFlags::HOST_CACHED,
                vk::MemoryPropertyFlags::HOST_VISIBLE | vk::MemoryPropertyFlags::HOST_COHERENT,
            ],
        )?;
        // SAFETY: freshly allocated host-visible memory, mapped once for its lifetime.
        let ptr = unsafe {
            self.ctx
                .device
                .map_memory(raw.memory, 0, vk::WHOLE_SIZE, vk::MemoryMapFlags::empty())
        };
        let ptr = match ptr {
            Ok(p) => p as *mut u8,
            Err(r) => {
                self.destroy_buffer(raw);
                return Err(Error::vk("vkMapMemory", r));
            }
        };
        st.staging.push(StagingChunk {
            raw,
            ptr,
            used: bytes,
        });
        Ok((st.staging.len() - 1, 0))
    }

    /// The pipeline of `kernel` with the bindings of the bit set `half` stored as f16.
    fn pipeline(&self, st: &mut State, kernel: Kernel, half: u32) -> Result<()> {
        if st.pipelines.contains_key(&(kernel.name, half)) {
            return Ok(());
        }
        let source = crate::kernels::compose_with(kernel.source, half)
            .map_err(|e| Error::Shape(format!("{}: {e}", kernel.name)))?;
        let info = compile_wgsl(kernel.name, &source)?;
        let d = &self.ctx.device;
        let bindings: Vec<vk::DescriptorSetLayoutBinding<'_>> = info
            .bindings
            .iter()
            .enumerate()
            .map(|(i, k)| {
                vk::DescriptorSetLayoutBinding::default()
                    .binding(i as u32)
                    .descriptor_type(match k {
                        BindingKind::Uniform => vk::DescriptorType::UNIFORM_BUFFER,
                        _ => vk::DescriptorType::STORAGE_BUFFER,
                    })
                    .descriptor_count(1)
                    .stage_flags(vk::ShaderStageFlags::COMPUTE)
            })
            .collect();
        let ranges = [vk::PushConstantRange {
            stage_flags: vk::ShaderStageFlags::COMPUTE,
            offset: 0,
            size: info.push_size,
        }];
        if info.push_size > self.ctx.limits.max_push_constants_size {
            return Err(Error::Shader(format!(
                "{}: immediate block too large",
                kernel.name
            )));
        }
        let entry = std::ffi::CString::new(info.entry.clone())
            .map_err(|_| Error::Shader(format!("{}: bad entry name", kernel.name)))?;
        // SAFETY: create infos point at locals; failures destroy what was made.
        unsafe {
            let set_layout = vkr(
                "vkCreateDescriptorSetLayout",
                d.create_descriptor_set_layout(
                    &vk::DescriptorSetLayoutCreateInfo::default().bindings(&bindings),
                    None,
                ),
            )?;
            let sets = [set_layout];
            let mut lci = vk::PipelineLayoutCreateInfo::default().set_layouts(&sets);
            if info.push_size > 0 {
                lci = lci.push_constant_ranges(&ranges);
            }
            let layout = match d.create_pipeline_layout(&lci, None) {
                Ok(l) => l,
                Err(r) => {
                    d.destroy_descriptor_set_layout(set_layout, None);
                    return Err(Error::vk("vkCreatePipelineLayout", r));
                }
            };
            let module = match d.create_shader_module(
                &vk::ShaderModuleCreateInfo::default().code(&info.spirv),
                None,
            ) {
                Ok(m) => m,
                Err(r) => {
                    d.destroy_pipeline_layout(layout, None);
                    d.destroy_descriptor_set_layout(set_layout, None);
                    return Err(Error::vk("vkCreateShaderModule", r));
                }
            };
            let stage = vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::COMPUTE)
                .module(module)
                .name(&entry);
            let ci = [vk::ComputePipelineCreateInfo::default()
                .stage(stage)
                .layout(layout)];
            let made = d.create_compute_pipelines(vk::PipelineCache::null(), &ci, None);
            d.destroy_shader_module(module, None);
            let pipeline = match made {
                Ok(p) => p[0],
                Err((_, r)) => {
                    d.destroy_pipeline_layout(layout, None);
                    d.destroy_descriptor_set_layout(set_layout, None);
                    return Err(Error::vk("vkCreateComputePipelines", r));
                }
            };
            st.pipelines.insert(
                (kernel.name, half),
                Pipeline {
                    info,
                    set_layout,
                    layout,
                    pipeline,
                    pools: Vec::new(),
                    cur: 0,
                    used: 0,
                },
            );
        }
        Ok(())
    }

    fn descriptor_set(
        &self,
        st: &mut State,
        key: (&'static str, u32),
        set_layout: vk::DescriptorSetLayout,
    ) -> Result<vk::DescriptorSet> {
        let d = &self.ctx.device;
        let Some(p) = st.pipelines.get_mut(&key) else {
            return Err(Error::Shader(format!("{}: no pipeline", key.0)));
        };
        if p.used == SETS_PER_POOL {
            p.cur += 1;
            p.used = 0;
        }
        if p.cur == p.pools.len() {
            let n_storage = p
                .info
                .bindings
                .iter()
                .filter(|b| **b != BindingKind::Uniform)
                .count();
            let n_uniform = p.info.bindings.len() - n_storage;
            let mut sizes = Vec::new();
            if n_storage > 0 {
                sizes.push(vk::DescriptorPoolSize {
                    ty: vk::DescriptorType::STORAGE_BUFFER,
                    descriptor_count: n_storage as u32 * SETS_PER_POOL,
                });
            }
            if n_uniform > 0 {
                sizes.push(vk::DescriptorPoolSize {
                    ty: vk::DescriptorType::UNIFORM_BUFFER,
                    descriptor_count: n_uniform as u32 * SETS_PER_POOL,
                });
            }
            if sizes.is_empty() {
                sizes.push(vk::DescriptorPoolSize {
                    ty: vk::DescriptorType::STORAGE_BUFFER,
                    descriptor_count: 1,
                });
            }
            let ci = vk::DescriptorPoolCreateInfo::default()
                .max_sets(SETS_PER_POOL)
                .pool_sizes(&sizes);
            // SAFETY: valid create info.
            let pool = vkr("vkCreateDescriptorPool", unsafe {
                d.create_descriptor_pool(&ci, None)
            })?;
            p.pools.push(pool);
        }
        let layouts = [set_layout];
        let ai = vk::DescriptorSetAllocateInfo::default()
            .descriptor_pool(p.pools[p.cur])
            .set_layouts(&layouts);
        // SAFETY: the pool has room (counted) and was made for this layout.
        let set = vkr("vkAllocateDescriptorSets", unsafe {
            d.allocate_descriptor_sets(&ai)
        })?[0];
        p.used += 1;
        Ok(set)
    }

    /// [`Shared::begin`], then the barrier a transfer command reading `reads` and writing
    /// `writes` needs ([`Shared::hazard`] at the transfer stage).
    fn begin_transfer(
        &self,
        st: &mut State,
        reads: &[vk::Buffer],
        writes: &[vk::Buffer],
    ) -> Result<()> {
        self.begin(st)?;
        self.hazard(st, reads, writes, vk::PipelineStageFlags::TRANSFER);
        Ok(())
    }

    fn begin(&self, st: &mut State) -> Result<()> {
        if st.recording {
            return Ok(());
        }
        let d = &self.ctx.device;
        let bi = vk::CommandBufferBeginInfo::default()
            .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
        // SAFETY: the command buffer is in the initial state (pool reset after each flush).
        unsafe {
            vkr("vkBeginCommandBuffer", d.begin_command_buffer(st.cmd, &bi))?;
            if let Some(q) = st.query_pool {
                d.cmd_reset_query_pool(st.cmd, q, 0, MAX_QUERIES);
                d.cmd_write_timestamp(st.cmd, vk::PipelineStageFlags::TOP_OF_PIPE, q, 0);
            }
        }
        st.recording = true;
        st.hazards = Hazards::default();
        st.labels.clear();
        Ok(())
    }

    /// Inserts a barrier before a command of `stage` that reads `reads` and writes `writes`
    /// when it conflicts with an unsynchronised earlier command; then records its accesses.
    fn hazard(
        &self,
        st: &mut State,
        reads: &[vk::Buffer],
        writes: &[vk::Buffer],
        stage: vk::PipelineStageFlags,
    ) {
        let h = &mut st.hazards;
        let conflict = reads.iter().any(|b| h.written.contains(b))
            || writes
                .iter()
                .any(|b| h.written.contains(b) || h.read.contains(b));
        if conflict {
            let barrier = vk::MemoryBarrier::default()
                .src_access_mask(h.src_access)
                .dst_access_mask(
                    vk::AccessFlags::SHADER_READ
                        | vk::AccessFlags::SHADER_WRITE
                        | vk::AccessFlags::TRANSFER_READ
                        | vk::AccessFlags::TRANSFER_WRITE,
                );
            // SAFETY: recording state; stages are ones the compute queue supports.
            unsafe {
                self.ctx.device.cmd_pipeline_barrier(
                    st.cmd,
                    h.src_stages,
                    vk::PipelineStageFlags::COMPUTE_SHADER | vk::PipelineStageFlags::TRANSFER,
                    vk::DependencyFlags::empty(),
                    &[barrier],
                    &[],
                    &[],
                );
            }
            *h = Hazards::default();
        }
        h.src_stages |= stage;
        let write_access = if stage == vk::PipelineStageFlags::TRANSFER {
            vk::AccessFlags::TRANSFER_WRITE
        } else {
            vk::AccessFlags::SHADER_WRITE
        };
        if !writes.is_empty() {
            h.src_access |= write_access;
        }
        h.read.extend(reads.iter().copied());
        h.written.extend(writes.iter().copied());
    }

    fn timestamp(&self, st: &mut State, label: &'static str) {
        if let Some(q) = st.query_pool {
            let n = st.labels.len() as u32 + 1;
            if n < MAX_QUERIES {
                // SAFETY: recording state; query `n` was reset at `begin`.
                unsafe {
                    self.ctx.device.cmd_write_timestamp(
                        st.cmd,
                        vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                        q,
                        n,
                    )
                };
                st.labels.push(label);
            }
        }
    }

    fn submit(&self, st: &mut State) -> Result<()> {
        if !st.recording {
            return Ok(());
        }
        let d = &self.ctx.device;
        // SAFETY: recording state; all handles live; the fence is unsignalled.
        unsafe {
            if !st.readbacks.is_empty() {
                let barrier = vk::MemoryBarrier::default()
                    .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                    .dst_access_mask(vk::AccessFlags::HOST_READ);
                d.cmd_pipeline_barrier(
                    st.cmd,
                    vk::PipelineStageFlags::TRANSFER,
                    vk::PipelineStageFlags::HOST,
                    vk::DependencyFlags::empty(),
                    &[barrier],
                    &[],
                    &[],
                );
            }
            vkr("vkEndCommandBuffer", d.end_command_buffer(st.cmd))?;
            st.recording = false;
            let cmds = [st.cmd];
            let si = [vk::SubmitInfo::default().command_buffers(&cmds)];
            vkr(
                "vkQueueSubmit",
                d.queue_submit(self.ctx.queue, &si, st.fence),
            )?;
            let timeout_ms = self.ctx.options.timeout_ms_on(self.ctx.info.kind);
            let timeout_ns = timeout_ms.saturating_mul(1_000_000);
            match d.wait_for_fences(&[st.fence], true, timeout_ns) {
                Ok(()) => {}
                Err(vk::Result::TIMEOUT) => {
                    return Err(Error::Timeout(timeout_ms));
                }
                Err(r) => return Err(Error::vk("vkWaitForFences", r)),
            }
            vkr("vkResetFences", d.reset_fences(&[st.fence]))?;
            // Timings.
            st.timings.clear();
            if let Some(q) = st.query_pool
                && !st.labels.is_empty()
            {
                let mut raw = std::vec![0u64; st.labels.len() + 1];
                vkr(
                    "vkGetQueryPoolResults",
                    d.get_query_pool_results(
                        q,
                        0,
                        &mut raw,
                        vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
                    ),
                )?;
                let period = f64::from(self.ctx.info.timestamp_period_ns.unwrap_or(1.0));
                let mask = self.ctx.timestamp_mask;
                for (i, label) in st.labels.iter().enumerate() {
                    let ticks = raw[i + 1].wrapping_sub(raw[i]) & mask;
                    st.timings.push(OpTiming {
                        name: label,
                        gpu_ns: ticks as f64 * period,
                    });
                }
            }
            // Readbacks.
            let mut results = std::vec![Vec::new(); st.readbacks.len()];
            for rb in core::mem::take(&mut st.readbacks) {
                if rb.len > 0 {
                    let c = &st.staging[rb.chunk];
                    let s = core::slice::from_raw_parts(c.ptr.add(rb.offset as usize), rb.len);
                    if rb.slot >= results.len() {
                        results.resize(rb.slot + 1, Vec::new());
                    }
                    results[rb.slot] = s.to_vec();
                }
            }
            st.results = results;
            // Recycle per-flush resources.
            vkr(
                "vkResetCommandPool",
                d.reset_command_pool(st.command_pool, vk::CommandPoolResetFlags::empty()),
            )?;
            for p in st.pipelines.values_mut() {
                for pool in &p.pools {
                    vkr(
                        "vkResetDescriptorPool",
                        d.reset_descriptor_pool(*pool, vk::DescriptorPoolResetFlags::empty()),
                    )?;
                }
                // Keep the pools; start again from the first.
                p.cur = 0;
                p.used = 0;
            }
            for c in &mut st.staging {
                c.used = 0;
            }
        }
        Ok(())
    }
}

impl Drop for Shared {
    fn drop(&mut self) {
        let d = &self.ctx.device;
        let Ok(st) = self.state.get_mut() else { return };
        if st.lost.is_some() {
            // A hung or lost device may still own these objects: leak them rather than
            // destroy objects in use (the process is expected to fall back or exit).
            std::eprintln!("gpu-vk: device lost or hung; leaking its Vulkan objects");
            self.ctx
                .leak
                .store(true, std::sync::atomic::Ordering::Relaxed);
            return;
        }
        // SAFETY: after `device_wait_idle` nothing is in use; each object is destroyed once.
        unsafe {
            let _ = d.device_wait_idle();
            for (_, p) in st.pipelines.drain() {
                for pool in p.pools {
                    d.destroy_descriptor_pool(pool, None);
                }
                d.destroy_pipeline(p.pipeline, None);
                d.destroy_pipeline_layout(p.layout, None);
                d.destroy_descriptor_set_layout(p.set_layout, None);
            }
            for (_, v) in st.pool.drain() {
                for raw in v {
                    d.destroy_buffer(raw.buffer, None);
                    d.free_memory(raw.memory, None);
                }
            }
            for c in st.staging.drain(..) {
                d.unmap_memory(c.raw.memory);
                d.destroy_buffer(c.raw.buffer, None);
                d.free_memory(c.raw.memory, None);
            }
            if let Some(q) = st.query_pool.take() {
                d.destroy_query_pool(q, None);
            }
            d.destroy_fence(st.fence, None);
            d.destroy_command_pool(st.command_pool, None);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::size_class;

    #[test]
    fn size_classes() {
        assert_eq!(size_class(0), 256);
        assert_eq!(size_class(256), 256);
        assert_eq!(size_class(257), 384);
        assert_eq!(size_class(384), 384);
        assert_eq!(size_class(385), 512);
        assert_eq!(size_class(1000), 1024);
        assert_eq!(size_class(700), 768);
    }
}
