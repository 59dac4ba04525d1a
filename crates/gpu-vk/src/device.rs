//! Loader, instance, validation messenger, device selection, logical device.

use crate::error::{Error, Result};
use ash::vk;
use std::boxed::Box;
use std::ffi::{CStr, c_void};
use std::format;
use std::string::{String, ToString};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::vec::Vec;

/// The environment variable that picks a device: an index into the list that
/// [`list_devices`] prints, or a case-insensitive substring of the device name.
pub const DEVICE_ENV: &str = "ONEOCC_VK_DEVICE";
/// The environment variable that turns the Khronos validation layer on (`1`).
pub const VALIDATION_ENV: &str = "ONEOCC_VK_VALIDATION";
/// The environment variable that sets the fence timeout in milliseconds.
pub const TIMEOUT_ENV: &str = "ONEOCC_VK_TIMEOUT_MS";
/// The fence timeout of a GPU, in milliseconds.
pub const DEFAULT_TIMEOUT_MS: u64 = 120_000;
/// The fence timeout of a CPU implementation (lavapipe), in milliseconds: it compiles a
/// kernel on its first dispatch, inside the submission (25-75 s for a GEMM variant on two
/// cores with a cold shader cache), so a graph's first run can take minutes.
pub const CPU_DEVICE_TIMEOUT_MS: u64 = 900_000;
/// The environment variable that picks how activations are stored: `f32` (the default) or
/// `f16` ([`Storage::F16`]).
pub const STORAGE_ENV: &str = "ONEOCC_VK_STORAGE";

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// How to open the backend.
#[derive(Debug, Clone)]
pub struct Options {
    /// Device choice: an index into the physical-device list or a name substring; `None`
    /// ranks discrete GPU, integrated GPU, virtual GPU, CPU (lavapipe), other.
    pub device: Option<String>,
    /// Enable `VK_LAYER_KHRONOS_validation` with synchronisation validation; its messages
    /// are printed to stderr and kept ([`crate::Gpu::validation_messages`]).
    pub validation: bool,
    /// Record a timestamp after every command (when the queue supports timestamps).
    pub timestamps: bool,
    /// How long to wait for one submission before calling the device hung; `None`:
    /// [`DEFAULT_TIMEOUT_MS`], or [`CPU_DEVICE_TIMEOUT_MS`] on a CPU implementation.
    pub timeout_ms: Option<u64>,
    /// How the backend stores the tensors its ops write ([`Storage::F16`] needs a device
    /// with `shaderFloat16` and `storageBuffer16BitAccess`).
    pub storage: Storage,
}

/// How a buffer stores real numbers. Kernels compute in `f32` either way: an `f16` buffer
/// is converted as it is read, and each value written is rounded to the nearest `f16`
/// (relative error at most 2^-11 for normal values, magnitudes up to 65504).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Storage {
    /// IEEE binary32, 4 bytes.
    #[default]
    F32,
    /// IEEE binary16, 2 bytes: half the memory traffic of the activations.
    F16,
}

impl Storage {
    /// Bytes per element.
    pub fn bytes(self) -> usize {
        match self {
            Storage::F32 => 4,
            Storage::F16 => 2,
        }
    }

    /// The unit roundoff of one stored value: 0 for `f32` (stored exactly), 2^-11 for `f16`.
    pub fn unit_roundoff(self) -> f64 {
        match self {
            Storage::F32 => 0.0,
            Storage::F16 => 1.0 / 2048.0,
        }
    }
}

impl Default for Options {
    fn default() -> Self {
        Options {
            device: None,
            validation: false,
            timestamps: true,
            timeout_ms: None,
            storage: Storage::F32,
        }
    }
}

impl Options {
    /// The fence timeout on a device of `kind`, in milliseconds.
    pub fn timeout_ms_on(&self, kind: DeviceKind) -> u64 {
        self.timeout_ms.unwrap_or(match kind {
            DeviceKind::Cpu => CPU_DEVICE_TIMEOUT_MS,
            _ => DEFAULT_TIMEOUT_MS,
        })
    }

    /// Defaults overridden by [`DEVICE_ENV`], [`VALIDATION_ENV`], [`TIMEOUT_ENV`] and
    /// [`STORAGE_ENV`] (an unknown storage name keeps `f32`).
    pub fn from_env() -> Self {
        let mut o = Options::default();
        if let Ok(d) = std::env::var(DEVICE_ENV)
            && !d.trim().is_empty()
        {
            o.device = Some(d.trim().to_string());
        }
        if let Ok(v) = std::env::var(VALIDATION_ENV) {
            o.validation = matches!(v.trim(), "1" | "true" | "yes" | "on");
        }
        if let Some(ms) = std::env::var(TIMEOUT_ENV)
            .ok()
            .and_then(|v| v.trim().parse().ok())
        {
            o.timeout_ms = Some(ms);
        }
        if let Ok(v) = std::env::var(STORAGE_ENV)
            && v.trim().eq_ignore_ascii_case("f16")
        {
            o.storage = Storage::F16;
        }
        o
    }
}

/// One physical device as the selection saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceInfo {
    /// Index in the instance's physical-device list (what [`DEVICE_ENV`] takes).
    pub index: usize,
    /// `deviceName`.
    pub name: String,
    /// Discrete, integrated, virtual, CPU or other.
    pub kind: DeviceKind,
    /// `apiVersion` as `major.minor.patch`.
    pub api_version: String,
    /// Nanoseconds per timestamp tick (`timestampPeriod`), `None` when the compute queue
    /// cannot write timestamps.
    pub timestamp_period_ns: Option<f32>,
    /// `shaderFloat16`, `storageBuffer16BitAccess` and `uniformAndStorageBuffer16BitAccess`
    /// supported: [`Storage::F16`] works.
    pub f16_storage: bool,
}

/// `VkPhysicalDeviceType`, in selection order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum DeviceKind {
    /// A discrete GPU.
    Discrete,
    /// An integrated GPU.
    Integrated,
    /// A virtual GPU.
    Virtual,
    /// A CPU implementation (Mesa lavapipe / llvmpipe, SwiftShader).
    Cpu,
    /// Anything else.
    Other,
}

impl DeviceKind {
    fn from_vk(t: vk::PhysicalDeviceType) -> Self {
        match t {
            vk::PhysicalDeviceType::DISCRETE_GPU => DeviceKind::Discrete,
            vk::PhysicalDeviceType::INTEGRATED_GPU => DeviceKind::Integrated,
            vk::PhysicalDeviceType::VIRTUAL_GPU => DeviceKind::Virtual,
            vk::PhysicalDeviceType::CPU => DeviceKind::Cpu,
            _ => DeviceKind::Other,
        }
    }
}

/// Validation messages collected by the debug messenger (kept alive as long as the instance).
pub(crate) type MessageSink = Mutex<Vec<String>>;

/// The immutable part of an open backend: every handle lives as long as this.
pub(crate) struct Context {
    pub entry: ash::Entry,
    pub instance: ash::Instance,
    pub debug: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    pub messages: Box<MessageSink>,
    pub info: DeviceInfo,
    pub memory: vk::PhysicalDeviceMemoryProperties,
    pub limits: vk::PhysicalDeviceLimits,
    pub device: ash::Device,
    pub queue: vk::Queue,
    pub queue_family: u32,
    pub timestamp_mask: u64,
    pub options: Options,
    /// Set when the device hung or was lost: `Drop` then leaks everything (the driver may
    /// still be using it) instead of destroying it.
    pub leak: AtomicBool,
}

fn load_entry() -> Result<ash::Entry> {
    // SAFETY: loading the system's Vulkan loader runs its initialisers; the loader is the
    // documented way to reach Vulkan and `Entry` keeps the library open while it lives.
    unsafe { ash::Entry::load() }.map_err(|e| Error::NoLoader(e.to_string()))
}

/// `true` when the Khronos validation layer is installed (the loader can be opened and
/// lists it).
pub fn validation_layer_available() -> bool {
    let Ok(entry) = load_entry() else {
        return false;
    };
    // SAFETY: plain enumeration on a loaded entry.
    let layers = unsafe { entry.enumerate_instance_layer_properties() }.unwrap_or_default();
    layers
        .iter()
        .any(|l| l.layer_name_as_c_str().ok() == Some(VALIDATION_LAYER))
}

unsafe extern "system" fn on_message(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    kind: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user: *mut c_void,
) -> vk::Bool32 {
    // Loader chatter (GENERAL) counts only when it is an error.
    let counts = kind.contains(vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION)
        || severity.contains(vk::DebugUtilsMessageSeverityFlagsEXT::ERROR);
    if counts && !data.is_null() && !user.is_null() {
        // SAFETY: the layer passes a valid callback-data struct for the duration of the call;
        // `user` is the `Box<MessageSink>` owned by the `Context`, which outlives the messenger.
        let (msg, sink) = unsafe {
            let d = &*data;
            let msg = if d.p_message.is_null() {
                String::from("(no message)")
            } else {
                CStr::from_ptr(d.p_message).to_string_lossy().into_owned()
            };
            (msg, &*(user as *const MessageSink))
        };
        let line = format!("[{severity:?} {kind:?}] {msg}");
        std::eprintln!("gpu-vk validation: {line}");
        if let Ok(mut v) = sink.lock() {
            v.push(line);
        }
    }
    vk::FALSE
}

fn version(v: u32) -> String {
    format!(
        "{}.{}.{}",
        vk::api_version_major(v),
        vk::api_version_minor(v),
        vk::api_version_patch(v)
    )
}

fn compute_family(instance: &ash::Instance, pd: vk::PhysicalDevice) -> Option<(u32, u32)> {
    // SAFETY: `pd` comes from this instance's enumeration.
    let families = unsafe { instance.get_physical_device_queue_family_properties(pd) };
    // Prefer a compute-only family (async compute), then any family with compute.
    let pick = |want_no_graphics: bool| {
        families.iter().enumerate().find(|(_, f)| {
            f.queue_flags.contains(vk::QueueFlags::COMPUTE)
                && (!want_no_graphics || !f.queue_flags.contains(vk::QueueFlags::GRAPHICS))
        })
    };
    pick(true)
        .or_else(|| pick(false))
        .map(|(i, f)| (i as u32, f.timestamp_valid_bits))
}

struct Candidate {
    pd: vk::PhysicalDevice,
    info: DeviceInfo,
    family: u32,
    ts_bits: u32,
    /// `VK_KHR_shader_float16_int8` must be enabled (a Vulkan 1.1 device with f16 storage).
    f16_extension: bool,
}

/// Whether `pd` can store f16 (`shaderFloat16`, `storageBuffer16BitAccess` and
/// `uniformAndStorageBuffer16BitAccess`), and whether that needs `VK_KHR_shader_float16_int8`
/// enabled (core from Vulkan 1.2).
fn f16_support(instance: &ash::Instance, pd: vk::PhysicalDevice, api: u32) -> (bool, bool) {
    let name = ash::khr::shader_float16_int8::NAME;
    // SAFETY: enumeration on a physical device of this instance.
    let has_extension = unsafe { instance.enumerate_device_extension_properties(pd) }
        .unwrap_or_default()
        .iter()
        .any(|e| e.extension_name_as_c_str().ok() == Some(name));
    let needs_extension = api < vk::API_VERSION_1_2;
    if needs_extension && !has_extension {
        return (false, false);
    }
    let mut f16 = vk::PhysicalDeviceShaderFloat16Int8Features::default();
    let mut storage16 = vk::PhysicalDevice16BitStorageFeatures::default();
    let mut features = vk::PhysicalDeviceFeatures2::default()
        .push_next(&mut f16)
        .push_next(&mut storage16);
    // SAFETY: the chain points at locals; both structs are known to a 1.1 instance with the
    // extension present (or core).
    unsafe { instance.get_physical_device_features2(pd, &mut features) };
    // naga declares `UniformAndStorageBuffer16BitAccess` with every f16 type, so it is
    // required (and enabled) too.
    let ok = f16.shader_float16 == vk::TRUE
        && storage16.storage_buffer16_bit_access == vk::TRUE
        && storage16.uniform_and_storage_buffer16_bit_access == vk::TRUE;
    (ok, ok && needs_extension)
}

fn candidates(instance: &ash::Instance) -> Result<Vec<Candidate>> {
    // SAFETY: enumeration on a live instance.
    let pds = unsafe { instance.enumerate_physical_devices() }
        .map_err(|r| Error::vk("vkEnumeratePhysicalDevices", r))?;
    let mut out = Vec::new();
    for (index, pd) in pds.into_iter().enumerate() {
        // SAFETY: `pd` is from this instance.
        let props = unsafe { instance.get_physical_device_properties(pd) };
        if props.api_version < vk::API_VERSION_1_1 {
            continue;
        }
        let Some((family, ts_bits)) = compute_family(instance, pd) else {
            continue;
        };
        let name = props
            .device_name_as_c_str()
            .map(|c| c.to_string_lossy().into_owned());
        let period = props.limits.timestamp_period;
        let (f16_storage, f16_extension) = f16_support(instance, pd, props.api_version);
        out.push(Candidate {
            pd,
            info: DeviceInfo {
                index,
                name: name.unwrap_or_else(|_| "?".to_string()),
                kind: DeviceKind::from_vk(props.device_type),
                api_version: version(props.api_version),
                timestamp_period_ns: (ts_bits > 0 && period > 0.0).then_some(period),
                f16_storage,
            },
            family,
            ts_bits,
            f16_extension,
        });
    }
    Ok(out)
}

fn choose(mut c: Vec<Candidate>, want: Option<&str>) -> Result<Candidate> {
    if c.is_empty() {
        return Err(Error::NoDevice);
    }
    match want {
        None => {
            c.sort_by_key(|c| (c.info.kind, c.info.index));
            Ok(c.swap_remove(0))
        }
        Some(w) => {
            let hit = if let Ok(i) = w.parse::<usize>() {
                c.iter().position(|c| c.info.index == i)
            } else {
                let w = w.to_lowercase();
                c.iter()
                    .position(|c| c.info.name.to_lowercase().contains(&w))
            };
            match hit {
                Some(i) => Ok(c.swap_remove(i)),
                None => {
                    let list: Vec<String> = c
                        .iter()
                        .map(|c| format!("{}: {}", c.info.index, c.info.name))
                        .collect();
                    Err(Error::DeviceNotFound(format!(
                        "{DEVICE_ENV}={w:?} (devices: {})",
                        list.join(", ")
                    )))
                }
            }
        }
    }
}

/// The usable devices (Vulkan 1.1, a compute queue), in enumeration order.
pub fn list_devices() -> Result<Vec<DeviceInfo>> {
    let entry = load_entry()?;
    let instance = create_instance(&entry, false)?.0;
    let c = candidates(&instance);
    // SAFETY: nothing made from the instance outlives this call.
    unsafe { instance.destroy_instance(None) };
    Ok(c?.into_iter().map(|c| c.info).collect())
}

/// Creates the instance; with `validation`, also returns whether synchronisation validation
/// could be chained.
fn create_instance(entry: &ash::Entry, validation: bool) -> Result<(ash::Instance, bool)> {
    let app = vk::ApplicationInfo::default()
        .application_name(c"oneocc")
        .engine_name(c"gpu-vk")
        .api_version(vk::API_VERSION_1_1);
    // SAFETY: enumeration on a loaded entry.
    let exts = unsafe { entry.enumerate_instance_extension_properties(None) }
        .map_err(Error::NoInstance)?;
    let has = |n: &CStr| {
        exts.iter()
            .any(|e| e.extension_name_as_c_str().ok() == Some(n))
    };
    let mut ext_names: Vec<*const i8> = Vec::new();
    let mut flags = vk::InstanceCreateFlags::empty();
    if has(ash::khr::portability_enumeration::NAME) {
        ext_names.push(ash::khr::portability_enumeration::NAME.as_ptr());
        flags |= vk::InstanceCreateFlags::ENUMERATE_PORTABILITY_KHR;
    }
    let mut layers: Vec<*const i8> = Vec::new();
    let mut sync_validation = false;
    if validation {
        if !validation_layer_available() {
            return Err(Error::NoValidationLayer);
        }
        layers.push(VALIDATION_LAYER.as_ptr());
        ext_names.push(ash::ext::debug_utils::NAME.as_ptr());
        // SAFETY: enumeration of the layer's own extensions.
        let layer_exts =
            unsafe { entry.enumerate_instance_extension_properties(Some(VALIDATION_LAYER)) }
                .unwrap_or_default();
        if layer_exts
            .iter()
            .any(|e| e.extension_name_as_c_str().ok() == Some(ash::ext::validation_features::NAME))
        {
            ext_names.push(ash::ext::validation_features::NAME.as_ptr());
            sync_validation = true;
        }
    }
    let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
    let mut features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
    let mut ci = vk::InstanceCreateInfo::default()
        .application_info(&app)
        .enabled_extension_names(&ext_names)
        .enabled_layer_names(&layers)
        .flags(flags);
    if sync_validation {
        ci = ci.push_next(&mut features);
    }
    // SAFETY: every pointer in `ci` refers to locals that outlive the call.
    let instance = unsafe { entry.create_instance(&ci, None) }.map_err(Error::NoInstance)?;
    Ok((instance, sync_validation))
}

fn find_memory(
    props: &vk::PhysicalDeviceMemoryProperties,
    type_bits: u32,
    want: &[vk::MemoryPropertyFlags],
) -> Option<u32> {
    for flags in want {
        for i in 0..props.memory_type_count {
            if type_bits & (1 << i) != 0
                && props.memory_types[i as usize]
                    .property_flags
                    .contains(*flags)
            {
                return Some(i);
            }
        }
    }
    None
}

impl Context {
    /// Loads Vulkan, creates the instance (and messenger), selects and opens the device.
    pub(crate) fn new(options: Options) -> Result<Self> {
        let entry = load_entry()?;
        let (instance, _) = create_instance(&entry, options.validation)?;
        let messages: Box<MessageSink> = Box::default();
        let debug = if options.validation {
            let du = ash::ext::debug_utils::Instance::new(&entry, &instance);
            let ci = vk::DebugUtilsMessengerCreateInfoEXT::default()
                .message_severity(
                    vk::DebugUtilsMessageSeverityFlagsEXT::WARNING
                        | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
                )
                .message_type(
                    vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                        | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                        | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
                )
                .pfn_user_callback(Some(on_message))
                .user_data(&*messages as *const MessageSink as *mut c_void);
            // SAFETY: `messages` is boxed (stable address) and outlives the messenger, which
            // `Drop for Context` destroys before the instance.
            match unsafe { du.create_debug_utils_messenger(&ci, None) } {
                Ok(m) => Some((du, m)),
                Err(r) => {
                    // SAFETY: nothing else was created from the instance yet.
                    unsafe { instance.destroy_instance(None) };
                    return Err(Error::vk("vkCreateDebugUtilsMessengerEXT", r));
                }
            }
        } else {
            None
        };
        let destroy_instance = |debug: &Option<(ash::ext::debug_utils::Instance, _)>| {
            // SAFETY: only the messenger was created from the instance.
            unsafe {
                if let Some((du, m)) = debug {
                    du.destroy_debug_utils_messenger(*m, None);
                }
                instance.destroy_instance(None);
            }
        };
        let picked = match candidates(&instance).and_then(|c| choose(c, options.device.as_deref()))
        {
            Ok(p) => p,
            Err(e) => {
                destroy_instance(&debug);
                return Err(e);
            }
        };
        if options.storage == Storage::F16 && !picked.info.f16_storage {
            destroy_instance(&debug);
            return Err(Error::Unsupported(format!(
                "{} lacks shaderFloat16 or 16-bit storage-buffer access, which f16 storage needs",
                picked.info.name
            )));
        }
        // SAFETY: `picked.pd` is from this instance.
        let (memory, props, feats) = unsafe {
            (
                instance.get_physical_device_memory_properties(picked.pd),
                instance.get_physical_device_properties(picked.pd),
                instance.get_physical_device_features(picked.pd),
            )
        };
        let prio = [1.0f32];
        let queues = [vk::DeviceQueueCreateInfo::default()
            .queue_family_index(picked.family)
            .queue_priorities(&prio)];
        // Out-of-range reads/writes of a buggy kernel stay inside the buffer instead of
        // taking the device down.
        let enabled = vk::PhysicalDeviceFeatures::default()
            .robust_buffer_access(feats.robust_buffer_access == vk::TRUE);
        let half = options.storage == Storage::F16;
        let mut f16 = vk::PhysicalDeviceShaderFloat16Int8Features::default().shader_float16(true);
        let mut storage16 = vk::PhysicalDevice16BitStorageFeatures::default()
            .storage_buffer16_bit_access(true)
            .uniform_and_storage_buffer16_bit_access(true);
        let extensions = [ash::khr::shader_float16_int8::NAME.as_ptr()];
        let mut ci = vk::DeviceCreateInfo::default()
            .queue_create_infos(&queues)
            .enabled_features(&enabled);
        if half {
            ci = ci.push_next(&mut f16).push_next(&mut storage16);
            if picked.f16_extension {
                ci = ci.enabled_extension_names(&extensions);
            }
        }
        // SAFETY: `ci` points at locals that outlive the call; the family index is valid.
        let device = match unsafe { instance.create_device(picked.pd, &ci, None) } {
            Ok(d) => d,
            Err(r) => {
                destroy_instance(&debug);
                return Err(Error::vk("vkCreateDevice", r));
            }
        };
        // SAFETY: queue 0 of the family we asked for exists.
        let queue = unsafe { device.get_device_queue(picked.family, 0) };
        let timestamp_mask = match picked.ts_bits {
            0 => 0,
            64.. => u64::MAX,
            b => (1u64 << b) - 1,
        };
        Ok(Context {
            entry,
            instance,
            debug,
            messages,
            info: picked.info,
            memory,
            limits: props.limits,
            device,
            queue,
            queue_family: picked.family,
            timestamp_mask,
            options,
            leak: AtomicBool::new(false),
        })
    }

    /// The memory type index for `bits` with the first property set of `want` that exists.
    pub(crate) fn memory_type(&self, bits: u32, want: &[vk::MemoryPropertyFlags]) -> Result<u32> {
        find_memory(&self.memory, bits, want).ok_or(Error::NoMemoryType)
    }
}

impl Drop for Context {
    fn drop(&mut self) {
        if self.leak.load(Ordering::Relaxed) {
            // Keep the loader mapped and the messenger's sink alive for a driver that may
            // still run.
            std::mem::forget(self.entry.clone());
            Box::leak(core::mem::take(&mut self.messages));
            return;
        }
        // SAFETY: the owner (`Shared`) destroyed every object made from the device and waited
        // for the queue to go idle before dropping the context.
        unsafe {
            self.device.destroy_device(None);
            if let Some((du, m)) = &self.debug {
                du.destroy_debug_utils_messenger(*m, None);
            }
            self.instance.destroy_instance(None);
        }
        let _ = &self.entry;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(index: usize, name: &str, kind: DeviceKind) -> Candidate {
        Candidate {
            pd: vk::PhysicalDevice::null(),
            info: DeviceInfo {
                index,
                name: name.to_string(),
                kind,
                api_version: "1.3.0".to_string(),
                timestamp_period_ns: None,
                f16_storage: false,
            },
            family: 0,
            ts_bits: 0,
            f16_extension: false,
        }
    }

    fn set() -> Vec<Candidate> {
        vec![
            cand(0, "llvmpipe (LLVM 15)", DeviceKind::Cpu),
            cand(1, "Intel UHD 630", DeviceKind::Integrated),
            cand(2, "NVIDIA H100", DeviceKind::Discrete),
        ]
    }

    #[test]
    fn ranks_discrete_then_integrated_then_cpu() {
        assert_eq!(choose(set(), None).unwrap().info.index, 2);
        assert_eq!(
            choose(set().into_iter().take(2).collect(), None)
                .unwrap()
                .info
                .index,
            1
        );
        assert_eq!(
            choose(set().into_iter().take(1).collect(), None)
                .unwrap()
                .info
                .index,
            0
        );
        assert!(matches!(choose(Vec::new(), None), Err(Error::NoDevice)));
    }

    #[test]
    fn env_choice_by_index_or_name() {
        assert_eq!(choose(set(), Some("0")).unwrap().info.index, 0);
        assert_eq!(choose(set(), Some("LLVMpipe")).unwrap().info.index, 0);
        assert_eq!(choose(set(), Some("intel")).unwrap().info.index, 1);
        let e = choose(set(), Some("radeon")).err().unwrap();
        assert!(e.is_unavailable());
        assert!(e.to_string().contains("NVIDIA H100"), "{e}");
        assert!(choose(set(), Some("7")).is_err());
    }
}
