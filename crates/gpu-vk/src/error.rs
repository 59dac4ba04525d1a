//! The one error type of the backend.

use ash::vk;
use std::fmt;
use std::string::String;

/// Everything that can go wrong in the Vulkan backend.
///
/// The first four variants and [`Error::Unsupported`] mean "no usable Vulkan here": a caller
/// turns them into the CPU path ([`Error::is_unavailable`]). The others are real failures of
/// a working device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Error {
    /// No Vulkan loader (`libvulkan.so.1`, `vulkan-1.dll`, ...) could be opened.
    NoLoader(String),
    /// The loader is there but no Vulkan 1.1 instance could be created (no ICD installed?).
    NoInstance(vk::Result),
    /// No physical device with a compute queue and Vulkan 1.1.
    NoDevice,
    /// `ONEOCC_VK_DEVICE` (or [`crate::Options::device`]) named no device; the text lists
    /// the devices that exist.
    DeviceNotFound(String),
    /// The validation layer was asked for but is not installed.
    NoValidationLayer,
    /// The device lacks a feature the options ask for (f16 storage); the text says which.
    Unsupported(String),
    /// A Vulkan call failed: which call, and its result code.
    Vk(&'static str, vk::Result),
    /// No memory type fits a buffer's needs.
    NoMemoryType,
    /// The device was lost (driver reset, GPU hang, removed device). The backend is dead:
    /// every later call returns this error too.
    DeviceLost,
    /// A submission did not finish within the fence timeout (milliseconds). The backend is
    /// treated as lost from then on.
    Timeout(u64),
    /// A WGSL kernel failed to parse, validate or translate (a bug in this crate).
    Shader(String),
    /// The shapes or sizes given to an op do not fit together.
    Shape(String),
}

impl Error {
    /// `true` when Vulkan is simply not usable on this machine (no loader, no driver, no
    /// device, no matching device): the caller should fall back to the CPU backend.
    pub fn is_unavailable(&self) -> bool {
        matches!(
            self,
            Error::NoLoader(_)
                | Error::NoInstance(_)
                | Error::NoDevice
                | Error::DeviceNotFound(_)
                | Error::Unsupported(_)
        )
    }

    /// Maps a failed call's result code, turning device loss into [`Error::DeviceLost`].
    pub(crate) fn vk(call: &'static str, r: vk::Result) -> Self {
        if r == vk::Result::ERROR_DEVICE_LOST {
            Error::DeviceLost
        } else {
            Error::Vk(call, r)
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::NoLoader(e) => write!(
                f,
                "no Vulkan loader could be opened ({e}); install libvulkan1 (and a driver such as \
                 mesa-vulkan-drivers) or use the CPU backend"
            ),
            Error::NoInstance(r) => write!(
                f,
                "no Vulkan 1.1 instance could be created ({r}); is a Vulkan driver (ICD) installed?"
            ),
            Error::NoDevice => write!(f, "no Vulkan 1.1 device with a compute queue"),
            Error::DeviceNotFound(s) => write!(f, "no Vulkan device matches {s}"),
            Error::NoValidationLayer => write!(
                f,
                "VK_LAYER_KHRONOS_validation is not installed (Debian: vulkan-validationlayers)"
            ),
            Error::Unsupported(s) => write!(f, "{s}"),
            Error::Vk(call, r) => write!(f, "{call} failed: {r}"),
            Error::NoMemoryType => write!(f, "no Vulkan memory type fits the buffer"),
            Error::DeviceLost => write!(f, "the Vulkan device was lost"),
            Error::Timeout(ms) => write!(
                f,
                "a Vulkan submission did not finish within {ms} ms (device hung?); the backend \
                 is disabled"
            ),
            Error::Shader(s) => write!(f, "WGSL kernel error: {s}"),
            Error::Shape(s) => write!(f, "shape error: {s}"),
        }
    }
}

impl std::error::Error for Error {}

/// Short for `Result<T, gpu_vk::Error>`.
pub type Result<T, E = Error> = core::result::Result<T, E>;
